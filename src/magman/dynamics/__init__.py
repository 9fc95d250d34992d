"""Plant models of balls rolling on the bowl, behind one interface.

* :mod:`magman.dynamics.base` -- :class:`PlantSpec` (everything the plant needs,
  in SI units) and :class:`PlantModel`, the interface every model implements;
* :mod:`magman.dynamics.simplified` -- the simplified model of Sec 3.9 extended
  to the slopes (generalised inertance 7/5 m, surface constraint z = h(x, y));
* :mod:`magman.dynamics.rolling` -- the exact rolling-without-slip model.

:func:`make_model` chooses one by name (``"simplified"`` or ``"rolling"``).
"""

from magman.dynamics.base import EVENTS, PlantModel, PlantSpec, make_model

__all__ = ["EVENTS", "PlantModel", "PlantSpec", "make_model"]
