"""What a controller's emitter returns: the C of its control law.

Every controller kind supplies one function ``emit_law(design, params, options,
writer) -> LawCode`` (``controllers/pole/codegen.py``, the state feedback of pole,
observer and lqr; ``controllers/lqi/codegen.py``), registered as its
``ControllerSpec.emit_c``; :func:`twabr_drake.codegen.chain.emit` wraps it in the
robot-side chain (sensing, observer, reference, torque limit). The law is two
C functions at file scope, with any static data they need:

.. code-block:: c

    static void law_reset(void);   /* at ARM: integrators to zero, warm starts cleared */
    static void law_step(const twabr_real x[6], const twabr_real r[2], twabr_real u[2]);

``x`` is the state the law acts on ([x m, v m/s, alpha rad, alpha_dot rad/s,
theta rad, theta_dot rad/s]: the observer's estimate or the sensed state),
``r`` the reference [x_r m, alpha_r rad] of this sample, ``u`` the wheel
torques [T_r, T_l] in N m (the chain clips them to the torque limit after).
``law_step`` may use ``int i, j`` loops of its own; no heap, no recursion.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class LawCode:
    """source : C text defining ``law_reset`` and ``law_step`` (and their static data).
    description : one line for the header. files : extra generated files
    {name: text} (e.g. a QP solver), compiled with the chain.
    """

    source: str
    description: str
    files: dict = dataclasses.field(default_factory=dict)
