"""The colours of the designs, shared by the figures and the timeline (one definition).

The paper's four designs keep fixed colours; any further design takes the next
unused colour of :data:`EXTRA_COLOURS` in order of appearance.  Colours are
matplotlib's Tableau names (``tab:blue``, ...); :data:`RGB` gives the same colours
as 8-bit RGB for rerun.
"""

from __future__ import annotations

from pipeline.analysis.report import ordered_designs

#: matplotlib's Tableau 10 colours as 8-bit RGB (``matplotlib.colors.TABLEAU_COLORS``)
RGB = {
    "tab:blue": (31, 119, 180),
    "tab:orange": (255, 127, 14),
    "tab:green": (44, 160, 44),
    "tab:red": (214, 39, 40),
    "tab:purple": (148, 103, 189),
    "tab:brown": (140, 86, 75),
    "tab:pink": (227, 119, 194),
    "tab:gray": (127, 127, 127),
    "tab:olive": (188, 189, 34),
    "tab:cyan": (23, 190, 207),
}
#: the paper's designs
DESIGN_COLOURS = {"poilc": "tab:blue", "ptype": "tab:orange", "ddoilc": "tab:green", "ddpilc": "tab:red"}
#: colours for any further design, in order of appearance
EXTRA_COLOURS = ("tab:purple", "tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan")


def design_colours(designs) -> dict[str, str]:
    """A colour name for each of ``designs``: fixed for the paper's designs, further colours for any others."""
    order = ordered_designs(designs)
    extra = iter(EXTRA_COLOURS * (1 + len(order) // len(EXTRA_COLOURS)))
    return {d: DESIGN_COLOURS.get(d) or next(extra) for d in order}


def design_rgb(designs) -> dict[str, tuple[int, int, int]]:
    """:func:`design_colours` as 8-bit RGB."""
    return {d: RGB[c] for d, c in design_colours(designs).items()}
