"""Pictures people look at (core/plots.py)."""

import numpy as np


def test_skin_sheet_draws_each_frame_side_and_front(tmp_path):
    """The retarget contact sheet (core.plots.skin_sheet): a column per frame, a row per view, one scale."""
    import matplotlib.image as mpimg
    from latenthuman.core.plots import skin_sheet

    v = np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0.1, 0.1, 1.7]], float)
    f = np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3], [0, 2, 3]])
    one, three = tmp_path / "one.png", tmp_path / "three.png"
    skin_sheet([("frame 1", v, f)], 0.0, one, title="a walk")
    skin_sheet([(f"frame {k}", v + [0.2 * k, 0, 0.01 * k], f) for k in range(3)], 0.0, three, title="a walk")
    a, b = mpimg.imread(one), mpimg.imread(three)
    assert b.shape[0] == a.shape[0] and b.shape[1] > 2.5 * a.shape[1]
    assert a.shape[0] > 1.6 * 300 * 0.9  # two views, each ~300 px high
    assert (a[..., :3] < 0.5).any()  # something dark was drawn (the floor line, the shaded body)
