"""The registry of ILC designs: one module per design, one line here.

Each entry is a :class:`~stages.laws.base.DesignSpec` (typed by the base classes:
:func:`~stages.laws.base.registered`); its key is the name used in ``params.yaml``
(``designs: [...]``) and as the parameter section.
"""

from stages.laws import ddoilc, ddpilc, poilc, ptype
from stages.laws.base import Design, DesignSpec, Params, RegisteredSpec, Setup, registered

DESIGNS: dict[str, RegisteredSpec] = {
    spec.name: spec
    for spec in (registered(poilc.SPEC), registered(ptype.SPEC), registered(ddoilc.SPEC), registered(ddpilc.SPEC))
}

__all__ = ["DESIGNS", "Design", "DesignSpec", "Params", "RegisteredSpec", "Setup"]
