"""Named system dependencies: one line naming the missing package and the command that installs it.

Sionna RT's CPU backend needs LLVM (``libllvm``), graph rendering needs Graphviz's ``dot``, the
HTML report's browser check needs ``chromium``. Their absence otherwise surfaces far from its
cause (a worker pool that breaks, a graphviz traceback); :func:`system_hint` recognises those
errors and :func:`require_executable` checks a program up front.
"""

from __future__ import annotations

import shutil

__all__ = [
    "SETUP_COMMAND",
    "SYSTEM_PACKAGES",
    "SystemDependencyError",
    "missing_line",
    "require_executable",
    "system_hint",
]

#: The repository's set-up script installs every system package below (Debian/Ubuntu).
SETUP_COMMAND = "bash scripts/setup.sh"
#: what is missing → (Debian package, what needs it)
SYSTEM_PACKAGES = {
    "llvm": ("libllvm19", "Sionna RT's CPU (LLVM) backend: ray tracing, the ray-traced sensor"),
    "dot": ("graphviz", "drawing factor graphs (isac render, fgraph.render)"),
    "chromium": ("chromium", "the HTML report's browser test"),
}

class SystemDependencyError(RuntimeError):
    """A missing system package; its message is one line naming the package and the fix (the
    ``isac`` command prints it without a traceback)."""


_LLVM_SIGNS = ("llvm", "libllvm", "drjit", "mitsuba variant", "jit_init")


def missing_line(what: str) -> str:
    """``"<what> is missing: install <package> (<used for>): sudo apt-get install … or
    bash scripts/setup.sh"``."""
    package, used_for = SYSTEM_PACKAGES[what]
    return (f"{what} is missing (needed for {used_for}): install the system package "
            f"{package!r} with `sudo apt-get install {package}` or run `{SETUP_COMMAND}`")


def system_hint(err: BaseException) -> str:
    """``"; <one line naming the package and the fix>"`` when ``err`` (or its cause) looks
    like a missing system dependency, else ``""`` (appended to failure messages)."""
    seen: set[int] = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        text = f"{type(err).__name__}: {err}".lower()
        if any(sign in text for sign in _LLVM_SIGNS):
            return "; " + missing_line("llvm")
        if "executablenotfound" in text or ("failed to execute" in text and "dot" in text):
            return "; " + missing_line("dot")
        err = err.__cause__ or err.__context__
    return ""


def require_executable(name: str) -> str:
    """The path of program ``name`` (``dot``, ``chromium``) on ``PATH``.

    Raises:
        SystemDependencyError: it is not installed, naming the package and the set-up command.
    """
    path = shutil.which(name) or (shutil.which("chromium-browser") if name == "chromium"
                                  else None)
    if path is None:
        raise SystemDependencyError(missing_line(name))
    return path
