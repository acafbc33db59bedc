"""The 123 named geometric error parameters: names, units and block layout (SPEC §4).

A leaf module: everything that knows how the error vector is laid out imports
it, and it imports nothing from hipcal. The order is the SPEC order: six leg
blocks of 19 in the order (1,1), (1,2), (1,3), (2,1), (2,2), (2,3), then the
platform-centre errors and the module azimuth errors.
"""

from __future__ import annotations

__all__ = ["LEG_PARAMETERS", "LEG_BLOCK", "ALL_NAMES", "parameter_names", "is_angle_name",
           "leg_slice", "platform_offset_slice", "module_angle_slice", "n_parameters"]

#: Per-leg block of 19 (SPEC §4), in order.
LEG_PARAMETERS: tuple[str, ...] = (
    "dL", "dl", "dra_x", "dra_y", "dra_z", "drb_x", "drb_y", "drb_z", "db",
    "da1", "da2", "da3", "da4", "da5", "dal1", "dal2", "dal3", "dal4", "dal5",
)
#: Length of one leg block.
LEG_BLOCK = len(LEG_PARAMETERS)
_ANGLE_BASES = frozenset({"db", "dal1", "dal2", "dal3", "dal4", "dal5", "dd"})


def parameter_names(n_platforms: int = 2) -> tuple[str, ...]:
    """All parameter names of a machine with ``n_platforms`` platforms (123 or 63)."""
    names = [f"{p}_{j}{i}" for j in range(1, n_platforms + 1) for i in (1, 2, 3)
             for p in LEG_PARAMETERS]
    for j in range(1, n_platforms + 1):
        names += [f"dX_o{j}", f"dY_o{j}", f"dZ_o{j}"]
    names += ["dd_1", "dd_2", "dd_3"]
    return tuple(names)


ALL_NAMES: frozenset[str] = frozenset(parameter_names(2))


def n_parameters(n_platforms: int = 2) -> int:
    """Length of the error vector: 60 n + 3 (123 for two platforms)."""
    return 60 * n_platforms + 3


def is_angle_name(name: str) -> bool:
    """True for parameters held in rad (deg in files)."""
    return name.rsplit("_", 1)[0] in _ANGLE_BASES


def leg_slice(platform: int, module: int) -> slice:
    """Slice of the 19 values of leg (platform, module), both 1-based."""
    start = LEG_BLOCK * (3 * (platform - 1) + module - 1)
    return slice(start, start + LEG_BLOCK)


def platform_offset_slice(platform: int, n_platforms: int = 2) -> slice:
    """Slice of (dX_oj, dY_oj, dZ_oj) of platform ``platform`` (1-based)."""
    start = 3 * LEG_BLOCK * n_platforms + 3 * (platform - 1)
    return slice(start, start + 3)


def module_angle_slice(n_platforms: int = 2) -> slice:
    """Slice of the module azimuth errors dd_1..dd_3."""
    n = n_parameters(n_platforms)
    return slice(n - 3, n)
