"""Plant models of balls rolling on the bowl, behind one interface.

* :mod:`magman.dynamics.base` -- :class:`PlantSpec` (everything the plant needs,
  in SI units), :class:`PlantModel`, the interface every model implements, and
  the registry of models (:func:`register_model`, :func:`make_model`);
* :mod:`magman.dynamics.forces` -- the forces on a ball's centre (coils,
  gravity, viscous friction, rolling resistance with static contact, the
  balls' attraction), shared by the models;
* :mod:`magman.dynamics.contacts` -- ball-ball contacts (overlap and impulse);
* :mod:`magman.dynamics.simplified` -- the simplified model of Sec 3.9 extended
  to the slopes (generalised inertance 7/5 m, surface constraint z = h(x, y));
* :mod:`magman.dynamics.rolling` -- the exact rolling-without-slip model.

:func:`make_model` builds one by name (``"simplified"`` or ``"rolling"``); each
is imported on first use.
"""

from magman.dynamics.base import (
    EVENTS,
    PlantModel,
    PlantSpec,
    make_model,
    model_names,
    register_model,
)

register_model("simplified", "magman.dynamics.simplified:SimplifiedModel")
register_model("rolling", "magman.dynamics.rolling:RollingModel")

__all__ = ["EVENTS", "PlantModel", "PlantSpec", "make_model", "model_names", "register_model"]
