"""C code generation of the robot-side chain (issue 18): :func:`emit` writes the
C99 of ``twabr_controller.h`` for a designed loop; :mod:`.sil` runs it in the
loop through ctypes; :mod:`.command` is ``twabr codegen``."""

from twabr_drake.codegen.chain import emit  # noqa: F401
