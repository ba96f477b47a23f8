"""The firmware against the host: build an int8 model, boot it in QEMU on a test split, compare every logit.

The host's integer engine (:func:`tinydrive.quant.engine.run`) is the oracle: a firmware whose
logits differ from it on any line does not compute the model, whatever its accuracy.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any


from tinydrive.data.dataset import Split
from tinydrive.errors import TargetError, printable
from tinydrive.quant.engine import run as run_engine
from tinydrive.quant.model import QuantModel
from tinydrive.targets.firmware import FirmwareConfig, build_firmware
from tinydrive.targets.memory import BOARDS, Memory, firmware_memory
from tinydrive.targets import qemu


@dataclass(frozen=True)
class FirmwareCheck:
    """One firmware run on a test split beside the host engine's logits."""

    model: str
    scheme: str
    config: FirmwareConfig
    #: The ELF (gone when the check built it in a temporary folder).
    elf: Path
    n: int
    accuracy: float
    lines_differing: int
    memory: Memory

    @property
    def equal_to_host(self) -> bool:
        """Whether every logit of every line is the host engine's."""
        return self.lines_differing == 0

    def to_json(self) -> dict[str, Any]:
        """The check as ``tinydrive targets run --json`` prints it (without the seed)."""
        m = self.memory
        return {"model": self.model, "scheme": self.scheme, "backend": self.config.backend, "opt": self.config.opt,
                "n": self.n, "accuracy": self.accuracy, "equal_to_host": self.equal_to_host,
                "lines_differing": self.lines_differing, "rom_bytes": m.rom_bytes, "ram_bytes": m.ram_bytes,
                "stack_bytes": m.stack_bytes, "fits": {board: m.fits(board) for board in BOARDS}}

    def require_equal(self, where: str | Path, seed: int | None = None) -> None:
        """Raise unless the firmware's logits are the host's on every line.

        Raises:
            TargetError: naming ``where``, the backend and how many lines differ.
        """
        if not self.equal_to_host:
            raise TargetError(f"{printable(str(where))}: the {self.config.backend} firmware's logits differ from the "
                              f"host engine's on {self.lines_differing} of {self.n} lines (seed {seed}): the firmware "
                              "does not compute this model")


def check_firmware(model: QuantModel, test: Split, config: FirmwareConfig | None = None,
                   folder: str | Path | None = None) -> FirmwareCheck:
    """Build ``model`` as firmware into ``folder`` (a temporary one if None), run it on ``test``, compare.

    Returns the accuracy on ``test``'s states, how many lines' logits differ from the host
    engine's, and the firmware's ROM, RAM and stack.

    Raises:
        TargetError: no cross compiler or QEMU, or the firmware failed (see :func:`build_firmware`,
            :func:`~tinydrive.targets.qemu.run_firmware`).
    """
    config = config or FirmwareConfig()
    with tempfile.TemporaryDirectory(prefix="tinydrive-fw-") as tmp:
        firmware = build_firmware(model, folder if folder is not None else tmp, config)
        result = qemu.run_firmware(firmware, test.lines)  # looked up on the module: a test may stand in for it
        memory = firmware_memory(firmware, result.stack_bytes)
    host = run_engine(model, test.lines)
    return FirmwareCheck(model=model.model, scheme=model.scheme, config=config, elf=firmware.elf, n=len(test),
                         accuracy=float((result.logits.argmax(axis=1) == test.states).mean()),
                         lines_differing=int((result.logits != host).any(axis=1).sum()), memory=memory)


__all__ = ["FirmwareCheck", "check_firmware"]
