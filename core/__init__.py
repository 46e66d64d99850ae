"""bpy-free numeric core of LatentHuman: skeleton, rotations, kinematics, frames, data, model,
extraction, fitting and metrics. Nothing in here may import bpy."""

from .errors import LatentHumanError, UserInputError

__all__ = ["LatentHumanError", "UserInputError"]
