"""The registry of ILC designs: one module per design, one line here.

Each entry is a :class:`~stages.laws.base.DesignSpec`; its key is the name used
in ``params.yaml`` (``designs: [...]``) and as the parameter section.
"""

from stages.laws import ddoilc, ddpilc, poilc, ptype
from stages.laws.base import Design, DesignSpec, Params, Setup

DESIGNS: dict[str, DesignSpec] = {spec.name: spec for spec in (poilc.SPEC, ptype.SPEC, ddoilc.SPEC, ddpilc.SPEC)}

__all__ = ["DESIGNS", "Design", "DesignSpec", "Params", "Setup"]
