"""What a pipeline needs, checked before its first stage: compilers, the emulator, CMSIS-NN, data, disk.

``tinydrive demo`` trains for minutes before its deploy stage needs the Arm
cross-compiler; found missing only then, the minutes are lost. So every job
checks what all its stages need first, prints what is there and what is
missing, and refuses at once (:class:`~tinydrive.errors.PrerequisiteError`)
when a required part is missing. An optional part (CMSIS-NN, a comparison;
the host C compiler, a speed-up) only changes what the job does, and the
report says so.

Each check runs the real thing where that is cheap: the cross-compiler
preprocesses ``#include <string.h>`` (Debian ships the header apart, in
``libnewlib-arm-none-eabi``), QEMU prints its version, the training kernels
compile and load.
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tinydrive.errors import PrerequisiteError, TinydriveError, printable

#: Free disk space a default demo run needs: its run directory took 139 MB on disk after a default demo
#: (``du -sh`` of a ``benchmarks/demo_time.py --keep`` run, issue 20: thousands of small JPEG files, 36 MB of
#: content), and the build caches a few more; asked with a margin.
DEMO_DISK_BYTES = 300 * 1024 ** 2
#: The same for ``tinydrive reproduce``: not measured; five networks x three seeds, their int8 models and
#: the replay, assumed to need at most this.
REPRODUCE_DISK_BYTES = 500 * 1024 ** 2
#: What the Debian packages the checks name are, for the line that installs them.
APT_LINE = "sudo apt-get install -y --no-install-recommends {packages}"


@dataclass(frozen=True)
class Requirement:
    """One thing a job needs.

    Attributes:
        name: what it is ("Arm cross-compiler").
        stages: the job's stages that use it.
        required: the job refuses to start without it; else it runs without (``effect`` says how).
        found: what was found (a path, a version), or None when it is missing.
        fix: how to get it (a Debian package, an environment variable, a folder).
        effect: what the job does without an optional part.
        package: the Debian package that provides it, when there is one.
    """

    name: str
    stages: tuple[str, ...]
    required: bool
    found: str | None
    fix: str
    effect: str = ""
    package: str = ""

    @property
    def ok(self) -> bool:
        """Whether it was found."""
        return self.found is not None


@dataclass(frozen=True)
class Prerequisites:
    """The outcome of the checks of one job (see :func:`check_demo`, :func:`check_reproduce`)."""

    job: str
    items: tuple[Requirement, ...]

    @property
    def missing(self) -> tuple[Requirement, ...]:
        """The required parts that are missing."""
        return tuple(r for r in self.items if r.required and not r.ok)

    @property
    def skipped(self) -> tuple[Requirement, ...]:
        """The optional parts that are missing (the job runs without them)."""
        return tuple(r for r in self.items if not r.required and not r.ok)

    def has(self, name: str) -> bool:
        """Whether the part called ``name`` was found."""
        return any(r.name == name and r.ok for r in self.items)

    def render(self) -> str:
        """The checks as lines for the terminal: one per part, then how to get what is missing."""
        lines = [f"{self.job} needs:"]
        for r in self.items:
            mark = "ok " if r.ok else ("MISSING" if r.required else "absent (optional)")
            where = r.found if r.ok else r.fix
            lines.append(f"  {mark:<18} {r.name} [{', '.join(r.stages)}]: {where}")
            if not r.ok and r.effect:
                lines.append(f"  {'':<18}   without it: {r.effect}")
        packages = sorted({r.package for r in self.missing if r.package})
        if packages:
            lines.append("install the missing packages with: " + APT_LINE.format(packages=" ".join(packages)))
        return "\n".join(lines)

    def require(self) -> None:
        """Refuse when a required part is missing.

        Raises:
            PrerequisiteError: naming every missing part and how to get it (nothing was run).
        """
        if self.missing:
            raise PrerequisiteError(f"{self.render()}\n{self.job}: {len(self.missing)} required part"
                                    f"{'s' if len(self.missing) > 1 else ''} missing "
                                    f"({', '.join(r.name for r in self.missing)}); nothing was run")

    def to_json(self) -> dict[str, Any]:
        """The checks as JSON-ready data (for the job's state file and report)."""
        return {"job": self.job, "items": [asdict(r) for r in self.items]}


def _run(command: list[str], stdin: str = "") -> subprocess.CompletedProcess | None:
    try:
        return subprocess.run(command, input=stdin, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None


def _cross_compiler(stages: tuple[str, ...]) -> list[Requirement]:
    from tinydrive.targets.firmware import CROSS_CC

    cc = shutil.which(CROSS_CC)
    items = [Requirement("Arm cross-compiler", stages, True, cc, f"{CROSS_CC} not on PATH: install Debian's "
                         "gcc-arm-none-eabi", package="gcc-arm-none-eabi")]
    header = None
    if cc is not None:
        result = _run([cc, "-mcpu=cortex-m4", "-mthumb", "-E", "-x", "c", "-"], "#include <string.h>\n")
        if result is not None and result.returncode == 0:
            header = "string.h found by " + Path(cc).name
    items.append(Requirement("Arm C library headers", stages, True, header,
                             "the cross-compiler cannot include <string.h>: install Debian's "
                             "libnewlib-arm-none-eabi", package="libnewlib-arm-none-eabi"))
    for tool in ("arm-none-eabi-ar", "arm-none-eabi-size"):
        items.append(Requirement(tool, stages, True, shutil.which(tool),
                                 f"{tool} not on PATH: install Debian's binutils-arm-none-eabi",
                                 package="binutils-arm-none-eabi"))
    return items


def _qemu(stages: tuple[str, ...]) -> Requirement:
    from tinydrive.targets.qemu import QEMU

    path = shutil.which(QEMU)
    found = None
    if path is not None:
        result = _run([path, "--version"])
        if result is not None and result.returncode == 0:
            found = f"{path} ({result.stdout.splitlines()[0].strip()})"
    return Requirement("QEMU (Arm system emulator)", stages, True, found,
                       f"{QEMU} not on PATH or not runnable: install Debian's qemu-system-arm",
                       package="qemu-system-arm")


def _unicorn(stages: tuple[str, ...]) -> Requirement:
    try:
        import unicorn

        found = f"unicorn {unicorn.__version__}"
    except ImportError as exc:
        found = None
        reason = str(exc)
    return Requirement("unicorn (cycle counting)", stages, True, found,
                       "" if found else f"cannot import unicorn ({reason}): pip install -e . installs it")


def _host_compiler(stages: tuple[str, ...]) -> Requirement:
    from tinydrive.train import kernels

    found = "the fused training kernels compiled and loaded" if kernels.available() else None
    return Requirement("host C compiler", stages, False, found,
                       "" if found else f"the fused training kernels are unavailable ({kernels.unavailable_reason()})"
                       ": install gcc", effect="training runs on PyTorch alone, several times slower", package="gcc")


def _cmsis_nn(stages: tuple[str, ...], override: str | None = None) -> Requirement:
    from tinydrive.paths import cmsis_nn_candidates
    from tinydrive.targets.cmsis import cmsis_core_include, cmsis_nn_dir

    try:
        folder = cmsis_nn_dir(override)
        cmsis_core_include(folder)
        found = str(folder)
    except TinydriveError:
        found = None
    looked = [str(override)] if override is not None else [str(p) for p in cmsis_nn_candidates()]
    return Requirement("CMSIS-NN sources", stages, False, found,
                       f"not found in {', '.join(looked)}: put Arm's CMSIS-NN sources (with the CMSIS-Core "
                       "headers beside them) in one of those folders, or set TINYDRIVE_CMSIS_NN to their folder",
                       effect="the CMSIS-NN and X-CUBE-AI rows of the targets tables, and the paper's figures "
                              "that need them, are skipped; energies use the stored CMSIS-NN calibration")


def _disk(out: Path, need: int, stages: tuple[str, ...]) -> Requirement:
    probe = out.resolve()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    found = f"{free / 1024 ** 2:,.0f} MB free at {printable(str(probe))}" if free >= need else None
    return Requirement("disk space", stages, True, found,
                       f"{free / 1024 ** 2:,.0f} MB free at {printable(str(probe))}, {need / 1024 ** 2:,.0f} MB "
                       "needed: free some space or choose another --out")


def check_demo(out: str | Path, cmsis_nn: str | None = None) -> Prerequisites:
    """Check what every stage of ``tinydrive demo`` needs (into the run directory ``out``)."""
    out = Path(out)
    firmware = ("deploy", "targets")
    items = [_host_compiler(("loop", "rules")), *_cross_compiler(firmware), _qemu(("deploy",)),
             _unicorn(("targets",)), _cmsis_nn(("targets",), cmsis_nn), _disk(out, DEMO_DISK_BYTES, ("all",))]
    return Prerequisites("tinydrive demo", tuple(items))


def check_reproduce(out: str | Path, data: str | Path | None = None, sets: tuple[str, ...] = (),
                    cmsis_nn: str | None = None) -> Prerequisites:
    """Check what every stage of ``tinydrive reproduce`` needs: the published ``sets`` in ``data`` as well."""
    from tinydrive.data.published import published_set

    out = Path(out)
    items = []
    for name in sets:
        try:
            found = str(published_set(name, data))
            fix = ""
        except TinydriveError as exc:
            found, fix = None, str(exc)
        items.append(Requirement(f"published {name}", ("audit", "train", "replay"), True, found, fix))
    items += [_host_compiler(("train", "replay")), *_cross_compiler(("targets",)), _unicorn(("targets",)),
              _cmsis_nn(("targets",), cmsis_nn), _disk(out, REPRODUCE_DISK_BYTES, ("all",))]
    return Prerequisites("tinydrive reproduce", tuple(items))


__all__ = ["DEMO_DISK_BYTES", "REPRODUCE_DISK_BYTES", "Prerequisites", "Requirement", "check_demo",
           "check_reproduce"]
