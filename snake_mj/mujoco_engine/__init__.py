"""The MuJoCo engine: the MJCF of models/ through MjSpec (model, chain_model) and its runner (sim).

Importing this package imports mujoco with SIGINT blocked (:func:`_import_mujoco`); every module of the project
that needs mujoco imports it through here first.
"""

from __future__ import annotations

import signal
import sys


def _import_mujoco() -> None:
    """Import mujoco with SIGINT blocked in this thread; a Ctrl-C that came meanwhile is delivered on unblocking.

    Why: mujoco imports glfw, and glfw's import starts a child Python to read its library's version
    (glfw.library._glfw_get_version). A terminal's Ctrl-C reaches the whole process group, that child included:
    landing while it started, it killed the child with a "Fatal Python error ... KeyboardInterrupt" traceback on the
    user's terminal beside the job's own one-line stop (CI, the Ctrl-C start-up test of issue 19). A blocked signal
    stays blocked in a child, across exec, so the child never sees it; this process sees it ~0.1 s later, when the
    import is done, and stops as it should.
    """
    if "mujoco" in sys.modules:
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        import mujoco  # noqa: F401
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


_import_mujoco()
