"""Generated C computes what the integer engine computes, bit for bit, for every network and scheme."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from tinydrive.deploy.c_export import export_c
from tinydrive.nets import MODEL_NAMES
from tinydrive.quant import QuantConfig, quantize
from tinydrive.quant import run as run_int8

HARNESS = r"""
#include <stdio.h>
#include <stdint.h>
#include HEADER
int main(int argc, char **argv)
{
    FILE *in, *out;
    uint8_t line[143];
    int8_t logits[7];
    if (argc != 3) return 2;
    in = fopen(argv[1], "rb");
    out = fopen(argv[2], "wb");
    if (!in || !out) return 2;
    while (fread(line, 1, 143, in) == 143) {
        int state = RUN(line, logits);
        fwrite(logits, 1, 7, out);
        fputc(state, out);
    }
    fclose(in);
    fclose(out);
    return 0;
}
"""


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
@pytest.mark.parametrize("scheme", ["tflite", "pow2"])
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_generated_c_equals_the_engine_on_the_whole_dset10_test_set(name, scheme, trained, dset10, tmp_path):
    q = quantize(trained[name], dset10.split("training").lines, QuantConfig(scheme=scheme))
    module = export_c(q, tmp_path / "c")
    harness = tmp_path / "harness.c"
    harness.write_text(HARNESS)
    exe = tmp_path / "run"
    build = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2",
                            f'-DHEADER="{module.header.name}"', f"-DRUN={module.function}",
                            "-I", str(module.header.parent), str(harness), str(module.source), "-o", str(exe)],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    code = re.sub(r"/\*.*?\*/", "", module.source.read_text(), flags=re.S)  # without comments
    assert not re.search(r"\b(float|double|malloc|calloc|free)\b", code)
    test = dset10.split("test")
    assert len(test) == 2466
    (tmp_path / "lines.bin").write_bytes(np.ascontiguousarray(test.lines).tobytes())
    subprocess.run([str(exe), str(tmp_path / "lines.bin"), str(tmp_path / "out.bin")], check=True)
    out = np.frombuffer((tmp_path / "out.bin").read_bytes(), dtype=np.int8).reshape(-1, 8)
    expected = run_int8(q, test.lines)
    assert np.array_equal(out[:, :7], expected)
    assert np.array_equal(out[:, 7].astype(np.int64), expected.argmax(axis=1))
    # the flash figure is what the compiler lays out: the sizes of the module's read-only symbols
    obj = tmp_path / "module.o"
    subprocess.run(["gcc", "-std=c99", "-O2", "-c", str(module.source), "-o", str(obj)], check=True)
    listing = subprocess.run(["nm", "-S", str(obj)], capture_output=True, text=True, check=True).stdout
    rows = [line.split() for line in listing.splitlines()]
    read_only = [int(row[1], 16) for row in rows if len(row) == 4 and row[2] in ("r", "R")]
    assert module.flash_bytes == sum(read_only) > 0


def test_every_c_source_the_generators_use_ships_in_the_wheel():
    """The C kept as C (deploy/c, targets/c) is all matched by pyproject's package-data, so an installed
    tinydrive finds what the generators paste and copy."""
    import fnmatch
    import tomllib
    from pathlib import Path

    import tinydrive
    from tinydrive.deploy.c_export import C_DIR, KERNELS_FILE
    from tinydrive.targets.cmsis import CMSIS_SOURCES
    from tinydrive.targets.cva_c import CVA_SOURCE
    from tinydrive.targets.dsp import DSP_SOURCES
    from tinydrive.link.device import DEVICE_SOURCES
    from tinydrive.link.native import SOURCES as LINK_HOST_SOURCES
    from tinydrive.targets.firmware import FIRMWARE_SOURCES
    from tinydrive.targets.accelerator import ACCELERATOR_SOURCES
    from tinydrive.targets.linkdevice import FLASH_HEADER, HARNESS
    from tinydrive.car.boards import BOARD_SOURCES
    from tinydrive.car.firmware import CONTROLLER_SOURCES
    from tinydrive.car.timing import TIMING_SOURCES

    root = Path(tinydrive.__file__).parent
    patterns = tomllib.loads((root.parents[1] / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["tinydrive"]
    used = [C_DIR / KERNELS_FILE, C_DIR / "td_batch.c"] + [
        root / "targets" / "c" / name for name in [*FIRMWARE_SOURCES, *DSP_SOURCES, *CMSIS_SOURCES, CVA_SOURCE, HARNESS,
                                                  FLASH_HEADER, *ACCELERATOR_SOURCES, *CONTROLLER_SOURCES,
                                                  *BOARD_SOURCES, *TIMING_SOURCES]]
    # the link: the host builds, the device's sources (the interpreter included by both schemes' files), the
    # headers, and the two drivers the tests and benchmarks build (td_link_check: sanitizers; td_link_emu: the M4)
    used += [*LINK_HOST_SOURCES] + [root / "link" / "c" / name for name in [
        *DEVICE_SOURCES, "td_device_host.c", "td_interp.c", "td_link.h", "td_device.h", "td_link_check.c",
        "td_link_emu.c"]]
    shipped = sorted((root / "deploy" / "c").iterdir()) + sorted((root / "targets" / "c").iterdir()) + sorted(
        (root / "link" / "c").iterdir())
    assert all(path.is_file() for path in used), [str(p) for p in used if not p.is_file()]
    assert set(used) == set(shipped)  # no C file left behind unused
    for path in shipped:
        relative = str(path.relative_to(root))
        assert any(fnmatch.fnmatch(relative, pattern) for pattern in patterns), relative
