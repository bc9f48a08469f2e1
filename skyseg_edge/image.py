"""The node image, built online or offline, with docker or podman (`skyseg-edge deploy image`).

Online: `ENGINE build -t TAG CONTEXT` with the Dockerfile's defaults (the `python:3.11-slim`
base from a registry, wheels from PyPI and PyTorch's CPU index).

Offline (`--offline`, an air-gapped ground station, or an engine without a registry):
1. a wheelhouse in `CONTEXT/deploy/wheels/`: the project's own wheel (`pip wheel --no-deps`,
   checkpoints included) and every wheel it needs for the image's Python (`pip download` for
   CPython 3.11 on manylinux x86-64, torch pinned to `TORCH_VERSION`; pip takes them from its
   configured indexes and find-links, so a local mirror or a folder of wheels will do);
2. the base image, if the engine does not have it: Debian bookworm (whose Python is 3.11) made
   with `debootstrap --variant=minbase --include=python3,python3-venv` from the Debian mirror
   apt uses (needs root and debootstrap), imported with `ENGINE import`;
3. `ENGINE build --network=none --build-arg BASE_IMAGE=... --build-arg WHEELS=wheelhouse`: the
   build itself touches no network.

The engine is docker if a docker daemon answers (`docker info`), else podman; `--engine` forces
one. Every step prints its duration. A step that fails is one `ImageError` line naming it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

#: The Python of both bases (python:3.11-slim and Debian bookworm): the wheelhouse's target.
IMAGE_PYTHON = "3.11"
#: The torch the Dockerfile installs (its CPU build).
TORCH_VERSION = "2.13.0"
DEFAULT_TAG = "skyseg-edge:0.1.0"
DEFAULT_BASE = "localhost/skyseg-base:bookworm"
DEBIAN_SUITE = "bookworm"
#: The wheelhouse, inside the build context (the Dockerfile mounts it at build time).
WHEELHOUSE = Path("deploy/wheels")
ENGINES = ("docker", "podman")
#: glibc of Debian bookworm is 2.36: every manylinux tag up to it, and the legacy aliases.
_PLATFORMS = [f"manylinux_2_{minor}_x86_64" for minor in range(36, 16, -1)] + ["manylinux2014_x86_64"]


class ImageError(RuntimeError):
    """A step of the image build failed; the message names it."""


@dataclass(frozen=True)
class Step:
    name: str
    seconds: float


def find_engine(preferred: str | None = None) -> str:
    """`preferred` if given (and on PATH), else docker if its daemon answers, else podman."""
    if preferred is not None:
        if shutil.which(preferred) is None:
            raise ImageError(f"{preferred} is not installed")
        return preferred
    if shutil.which("docker") and subprocess.run(["docker", "info"], capture_output=True).returncode == 0:
        return "docker"
    if shutil.which("podman"):
        return "podman"
    raise ImageError("no container engine: neither a docker daemon (docker info) nor podman answers")


def _run(name: str, argv: list[str], **kwargs) -> None:
    completed = subprocess.run(argv, capture_output=True, text=True, **kwargs)
    if completed.returncode != 0:
        lines = [line for line in (completed.stderr or completed.stdout).splitlines() if line.strip()]
        raise ImageError(f"{name} failed ({argv[0]} exited with {completed.returncode}): "
                         f"{lines[-1] if lines else 'no output'}")


def make_wheelhouse(context: Path, wheelhouse: Path) -> None:
    """The project's wheel and every wheel it needs for the image's Python, in `wheelhouse`."""
    wheelhouse.mkdir(parents=True, exist_ok=True)
    for old in wheelhouse.glob("skyseg_edge-*.whl"):
        old.unlink()
    pip = [sys.executable, "-m", "pip"]
    _run("the project's wheel", [*pip, "wheel", "--no-deps", "--wheel-dir",
                                 str(wheelhouse), str(context)])
    (project,) = wheelhouse.glob("skyseg_edge-*.whl")
    major, minor = IMAGE_PYTHON.split(".")
    targets = ["--only-binary=:all:", "--python-version", IMAGE_PYTHON, "--implementation", "cp",
               "--abi", f"cp{major}{minor}", "--abi", "abi3", "--abi", "none"]
    for platform in _PLATFORMS:
        targets += ["--platform", platform]
    _run("pip download", [*pip, "download", "--dest", str(wheelhouse), *targets,
                          f"torch=={TORCH_VERSION}", str(project)])


def image_exists(engine: str, name: str) -> bool:
    return subprocess.run([engine, "image", "inspect", name], capture_output=True).returncode == 0


def make_base(engine: str, name: str, mirror: str | None = None) -> None:
    """Debian bookworm with python3 and its venv module as image `name` (debootstrap, import)."""
    if shutil.which("debootstrap") is None:
        raise ImageError("debootstrap is not installed (apt-get install debootstrap), and the engine has no "
                         f"{name} image")
    if os.geteuid() != 0:
        raise ImageError("debootstrap needs root to make the base image")
    with tempfile.TemporaryDirectory(prefix="skyseg-base-") as tmp:
        root = Path(tmp) / "root"
        _run("debootstrap", ["debootstrap", "--variant=minbase", "--include=python3,python3-venv",
                             DEBIAN_SUITE, str(root), *([mirror] if mirror else [])])
        tar = subprocess.Popen(["tar", "-C", str(root), "-c", "."], stdout=subprocess.PIPE)
        try:
            _run(f"{engine} import", [engine, "import", "-", name], stdin=tar.stdout)
        finally:
            tar.stdout.close()
            tar.wait()


def build(context: Path, *, offline: bool, tag: str = DEFAULT_TAG, base: str = DEFAULT_BASE,
          engine: str | None = None, mirror: str | None = None, say=print) -> list[Step]:
    """Build the node image from `context` (module docstring); the steps taken and their times."""
    if not (context / "Dockerfile").is_file():
        raise ImageError(f"no Dockerfile in {context}: run from the project's folder or pass --context")
    engine = find_engine(engine)
    steps: list[Step] = []

    def step(name: str, action) -> None:
        say(f"{name} ...")
        started = time.monotonic()
        action()
        steps.append(Step(name, time.monotonic() - started))
        say(f"{name}: {steps[-1].seconds:.0f} s")

    argv = [engine, "build", "-t", tag, "-f", str(context / "Dockerfile")]
    if offline:
        step("wheelhouse", lambda: make_wheelhouse(context, context / WHEELHOUSE))
        if image_exists(engine, base):
            say(f"base image {base}: already there")
        else:
            step(f"base image {base}", lambda: make_base(engine, base, mirror))
        argv += ["--network=none", "--build-arg", f"BASE_IMAGE={base}", "--build-arg", "WHEELS=wheelhouse"]
    step(f"image {tag} ({engine})", lambda: _run(f"{engine} build", [*argv, str(context)]))
    return steps
