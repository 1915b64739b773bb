"""Colours of the tree's branches, shared by the figures, sumo-gui and the animations.

Pure data: matplotlib's ``tab`` colours by branch policy (or light colour), so a branch
looks the same in a figure, in sumo-gui and in a movie.
"""

from __future__ import annotations

#: RGB [0-255] of each branch policy.
BRANCH_RGB: dict[str, tuple[int, int, int]] = {
    "fast": (214, 39, 40),  # tab:red
    "keep": (31, 119, 180),  # tab:blue
    "slow": (44, 160, 44),  # tab:green
    "cross": (214, 39, 40),
    "stop": (44, 160, 44),
    "green": (44, 160, 44),
    "red": (214, 39, 40),
}

#: Colours of branches whose policy is none of the above, in turn.
OTHER_RGB: tuple[tuple[int, int, int], ...] = (
    (148, 103, 189),  # tab:purple
    (255, 127, 14),  # tab:orange
    (140, 86, 75),  # tab:brown
    (227, 119, 194),  # tab:pink
    (23, 190, 207),  # tab:cyan
)

#: The AV (SUMO's vehicle colour of the route file) and the HV.
AV_RGB = (255, 215, 0)
HV_RGB = (220, 30, 30)


def branch_rgb(policy: str, index: int = 0) -> tuple[int, int, int]:
    """RGB [0-255] of a branch: its policy's colour, else the ``index``-th other one."""
    return BRANCH_RGB.get(policy, OTHER_RGB[index % len(OTHER_RGB)])


def branch_hex(policy: str, index: int = 0) -> str:
    """The same colour as ``#rrggbb`` (matplotlib)."""
    r, g, b = branch_rgb(policy, index)
    return f"#{r:02x}{g:02x}{b:02x}"


def line_width(probability: float, thinnest: float, widest: float) -> float:
    """Line width growing with a branch's probability (clipped to ``[0, 1]``)."""
    return thinnest + (widest - thinnest) * min(1.0, max(0.0, probability))
