"""Exception types shared by the whole project.

Every error raised on bad user input is a subclass of :class:`GraspInputError` (itself a
``ValueError``), so the CLI can catch one type, print the message and exit non-zero. Messages say
what is wrong, where, and what would be valid.
"""


class GraspInputError(ValueError):
    """Base class of all errors caused by bad input (files, arrays, specs, configs)."""


class PointCloudError(GraspInputError):
    """A point cloud / normal set that cannot be used: NaN/inf, too few points, bad shapes."""


class MeshError(GraspInputError):
    """A mesh file that cannot be read, is empty, or is otherwise unusable."""


class HandSpecError(GraspInputError):
    """A hand spec (TOML + MJCF) naming missing bodies/sites/joints or holding invalid values."""


class ConfigError(GraspInputError):
    """A config file with unknown keys, wrong types or out-of-range values."""


class ResultExistsError(GraspInputError):
    """An output file already exists and overwriting was not requested (``--force``)."""


class ValidationError(GraspInputError):
    """Physics validation cannot run: a sweep directory that is missing files or does not match its
    hand/object, or grasp arrays of the wrong shape (``gpis-grasp validate``, ``render``)."""


class OptionError(GraspInputError):
    """An argument outside its valid set: an unknown method, back end or geometry type, or an array of
    the wrong shape for the hand or object it is used with (the message lists what is valid)."""


class OutputError(GraspInputError):
    """An output location that cannot be written: ``--out`` under a file, or in a directory without
    write permission (checked before any work, so nothing is computed in vain)."""
