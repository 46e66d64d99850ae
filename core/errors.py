"""Typed exceptions raised by the core; the CLI and operators turn them into messages."""


class LatentHumanError(Exception):
    """Base class of every error the core raises on purpose."""


class UserInputError(LatentHumanError, ValueError):
    """Something the user gave (a file, a parameter) is wrong; the message says what to do."""


class MissingDependencyError(LatentHumanError, ImportError):
    """An optional package is missing; the message names the pip extra that provides it."""
