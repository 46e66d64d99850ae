"""bpy-free numeric core of LatentHuman (docs/design.md, "Layers"). Nothing in here imports bpy.

* ``model``: skeleton, kinematics, the part SDF network, priors, the posed body's SDF, extraction
* ``fitting``: scans to bodies, clouds to motion
* ``retarget``: motion onto armatures
* ``training``: Anny bodies to a trained model
* ``io``: scans, motions and code files
* ``evaluation``: metrics, the held-out evaluation, synthetic scans
"""

from .errors import LatentHumanError, UserInputError

__all__ = ["LatentHumanError", "UserInputError"]
