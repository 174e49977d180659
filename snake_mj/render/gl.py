"""OpenGL backend for offscreen frames: EGL (a GPU, or Mesa's llvmpipe), else OSMesa.

MUJOCO_GL is read once, when ``mujoco`` is first imported (mujoco/rendering/classic/gl_context.py),
and the model code imports mujoco long before a video is asked for. So instead of
``mujoco.Renderer`` (whose context class is frozen at import time), the scene picks a backend with
:func:`choose_gl_backend` and creates that backend's GLContext (mujoco.egl / mujoco.osmesa /
mujoco.glfw) itself (:func:`gl_context_class`).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence

#: Backends tried in order when MUJOCO_GL is not set: GPU/EGL (Mesa llvmpipe without a GPU), then OSMesa.
PROBE_ORDER = ("egl", "osmesa")
_KNOWN_GL = ("egl", "osmesa", "glfw", "glx")
INSTALL_HINT = ("on Debian/Ubuntu: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 "
                 "(Mesa's EGL and OSMesa software rasterisers), or set MUJOCO_GL to a working backend")
# A probe renders one tiny frame with mujoco.Renderer in a fresh interpreter: a failed GL init
# (missing libEGL, no device) can abort or poison the process that tried it.
_PROBE_CODE = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); "
               "r = mujoco.Renderer(m, 16, 16); r.update_scene(mujoco.MjData(m)); r.render(); r.close()")

#: Where the `snake` program keeps a MUJOCO_GL that names no backend of :data:`_KNOWN_GL` (:func:`set_aside_mujoco_gl`),
#: for a rendering command to refuse.
ASIDE_ENV = "SNAKE_REFUSED_MUJOCO_GL"


def set_aside_mujoco_gl() -> None:
    """Take a MUJOCO_GL that names no backend of ours out of the environment (kept in ASIDE_ENV), before mujoco is
    first imported: ``import mujoco`` raises on a value it does not know (MUJOCO_GL=garbage failed `snake periodic
    --engine mujoco`, which renders nothing, as "simulation failed"), while only rendering reads it, and rendering
    here makes its own GL context (:func:`gl_context_class`) and refuses such a value (:func:`user_gl_error`)."""
    value = os.environ.get("MUJOCO_GL")
    if value is not None and value.strip().lower() not in _KNOWN_GL:
        del os.environ["MUJOCO_GL"]
        if value.strip():
            os.environ[ASIDE_ENV] = value


def user_gl_error() -> str | None:
    """Why the user's MUJOCO_GL cannot render offscreen frames (it names no backend of ours), or None."""
    value = os.environ.get(ASIDE_ENV) or os.environ.get("MUJOCO_GL", "")
    if value.strip() and value.strip().lower() not in _KNOWN_GL:
        return (f"MUJOCO_GL={value!r} cannot render offscreen frames; use one of {', '.join(_KNOWN_GL)} (or unset "
                f"it to auto-detect)")
    return None


class RenderBackendError(RuntimeError):
    """No OpenGL backend could be initialised for offscreen rendering."""


# -- backend selection ------------------------------------------------------------------------------


def probe_gl_backend(backend: str, timeout: float = 60.0) -> tuple[bool, str]:
    """Try ``MUJOCO_GL=backend`` in a subprocess; returns (works, why not)."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE_CODE], env=env, capture_output=True,
                             text=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return False, f"{type(exc).__name__}: {exc}"
    if res.returncode == 0:
        return True, ""
    lines = (res.stderr or res.stdout).strip().splitlines()
    return False, lines[-1] if lines else f"exit status {res.returncode}"


def choose_gl_backend(candidates: Sequence[str] = PROBE_ORDER, probe=probe_gl_backend) -> str:
    """The OpenGL backend for offscreen frames; sets os.environ["MUJOCO_GL"] to it.

    A MUJOCO_GL set by the user is respected (not probed). Otherwise each candidate is probed in
    a subprocess, in order (EGL first: hardware where a GPU exposes an EGL device, Mesa llvmpipe
    otherwise; then OSMesa), and the first that renders is chosen. Once set, the environment
    variable makes later calls return at once, and child processes inherit the choice.
    Raises RenderBackendError, naming each backend's failure and the packages to install.
    """
    why = user_gl_error()
    if why:
        raise RenderBackendError(why)
    user = os.environ.get("MUJOCO_GL", "").strip().lower()
    if user:
        return user
    failures = []
    for backend in candidates:
        ok, why = probe(backend)
        if ok:
            os.environ["MUJOCO_GL"] = backend
            return backend
        failures.append(f"  MUJOCO_GL={backend}: {why}")
    raise RenderBackendError("no OpenGL backend works for offscreen rendering:\n" + "\n".join(failures)
                             + f"\n{INSTALL_HINT}")


def gl_context_class(backend: str):
    """The GLContext class of a backend (imported only now: each sets PYOPENGL_PLATFORM on import)."""
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:  # glfw, glx: a hidden GLFW window (needs a display)
        from mujoco.glfw import GLContext
    return GLContext


