"""The training recipe in the README runs as written: every config loads, and a stage that starts from another
run (``init_from``) starts from the state file an earlier line of the recipe writes."""

import re
from pathlib import Path

from latenthuman.core.training.trainer import STATE_FILE, TrainConfig

ROOT = Path(__file__).resolve().parents[1]


def test_every_config_loads():
    for path in sorted((ROOT / "configs").glob("*.json")):
        TrainConfig.load(str(path))


def test_the_readme_recipe_chains_its_stages():
    readme = (ROOT / "README.md").read_text()
    steps = re.findall(r"latenthuman train --config (configs/\S+\.json) --out (\S+)", readme)
    assert len(steps) >= 2, steps  # the shipped model has two stages
    written: list[str] = []
    for config, out in steps:
        cfg = TrainConfig.load(str(ROOT / config))
        if cfg.init_from:
            assert cfg.init_from in written, f"{config} starts from {cfg.init_from}; the recipe writes {written}"
        written.append(f"{out}/{STATE_FILE}")
    ship = re.search(r"latenthuman ship --sdf (\S+)/latenthuman\.safetensors", readme)
    assert ship and ship.group(1) == steps[-1][1], "the recipe ships its last stage"
