"""``tinydrive targets``: the int8 models as Cortex-M4 firmware on an emulated board, the MCUs' costs, Fig. 4."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from tinydrive.cli.options import (KernelBackend, json_option, model_seed_option, old_model_seed_option, out, print_json, quantized_argument,
                                   quiet_option)

NAME = "targets"
app = typer.Typer(help="Microcontroller targets: the int8 models as Cortex-M4 firmware on an emulated board. "
                  "`targets build Q --out DIR`, `targets run Q --data PATH`, `targets estimate Q`, "
                  "`targets constants`, `targets check-paper`, `targets pareto Q... --out DIR`.")


def _backend_option():
    return typer.Option("tinydrive", "--backend", help="What runs the layers: tinydrive (our Cortex-M4 DSP kernels), "
                        "cmsis-nn (Arm's CMSIS-NN, tflite scheme) or reference (the plain generated C).")


def _opt_option():
    return typer.Option("-O2", "--opt", help="Optimisation level: -O2 or -Os.")


def _cmsis_nn_option():
    return typer.Option(None, "--cmsis-nn", help="CMSIS-NN source folder for --backend cmsis-nn (default: "
                        "$TINYDRIVE_CMSIS_NN, else ../shared/third_party/CMSIS-NN beside the repository).")


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


@app.command("build")
def targets_build(
    quantized: Path = quantized_argument(),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Output directory (new): fw.elf and its sources."),
    backend: KernelBackend = _backend_option(),
    opt: str = _opt_option(),
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    seed: Optional[int] = model_seed_option(),
    _seed: Optional[str] = old_model_seed_option(),
) -> None:
    """Cross-compile an int8 model into Cortex-M4 firmware for QEMU's mps2-an386 board."""
    from tinydrive.quant.store import pick_seed
    from tinydrive.storage import require_new_output, staged_directory
    from tinydrive.targets import FirmwareConfig, build_firmware

    config = FirmwareConfig(backend=backend.value, opt=opt, cmsis_nn=str(cmsis_nn) if cmsis_nn else None)
    require_new_output(out_dir)
    _, model = pick_seed(quantized, seed)
    with staged_directory(out_dir) as partial:  # a failed build (no cross compiler, ...) leaves nothing at --out
        firmware = build_firmware(model, partial, config)
    out(str(out_dir / firmware.elf.relative_to(partial)))


@app.command("run")
def targets_run(
    quantized: Path = quantized_argument(),
    data: Path = typer.Option(..., "--data", "-d", help="A dataset whose test split the firmware runs."),
    backend: KernelBackend = _backend_option(),
    opt: str = _opt_option(),
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    seed: Optional[int] = model_seed_option(),
    _seed: Optional[str] = old_model_seed_option(),
    as_json: bool = json_option(),
) -> None:
    """Build the firmware, boot it in QEMU on the test split of DATA, and compare every logit with the host's.

    The report is printed either way; logits that differ from the host engine's on any line are a
    failure (exit 1, one line on stderr saying how many lines differ).
    """
    from tinydrive.data import load_dataset
    from tinydrive.quant.store import pick_seed
    from tinydrive.targets import FirmwareConfig
    from tinydrive.targets.agreement import check_firmware

    config = FirmwareConfig(backend=backend.value, opt=opt, cmsis_nn=str(cmsis_nn) if cmsis_nn else None)
    chosen, model = pick_seed(quantized, seed)
    check = check_firmware(model, load_dataset(data).split("test"), config)
    report, memory = {**check.to_json(), "seed": chosen}, check.memory
    if as_json:
        print_json(report)
    else:
        out(f"{check.model} int8 ({check.scheme}) on QEMU {config.backend} {config.opt}: {check.n} lines, "
            f"accuracy {100 * check.accuracy:.2f} %, logits equal to the host engine's: {check.equal_to_host}; "
            f"ROM {memory.rom_bytes} B, RAM {memory.ram_bytes} B (stack {memory.stack_bytes} B); fits "
            + ", ".join(f"{board} {'yes' if ok else 'NO'}" for board, ok in report["fits"].items()))
    check.require_equal(quantized, chosen)


@app.command("estimate")
def targets_estimate(
    quantized: Path = quantized_argument(),
    mcu: Optional[list[str]] = typer.Option(None, "--mcu", help="stm32l476, k64f or gap8; repeat (default: all)."),
    backend: Optional[list[str]] = typer.Option(None, "--backend", help="tinydrive, cmsis-nn, reference, x-cube-ai, "
                                                "pulp-nn or pulp-nn-1core; repeat (default: each MCU's all)."),
    layers: bool = typer.Option(False, "--layers", help="Per-layer rows too (cycles, MAC/cycle per stage)."),
    data: Optional[Path] = typer.Option(None, "--data", "-d", help="Dataset whose first test lines the firmware "
                                        "runs (default: the published Dset-1.0, else seeded random lines)."),
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    seed: Optional[int] = model_seed_option(),
    _seed: Optional[str] = old_model_seed_option(),
    quiet: bool = quiet_option(),
    as_json: bool = json_option(),
) -> None:
    """Latency, cycles, MAC/cycle, energy, ROM and RAM of an int8 model on each MCU and backend."""
    from tinydrive.quant.store import pick_seed
    from tinydrive.targets.constants import MCUS, check_backend, check_mcu
    from tinydrive.targets.estimate import estimate_on

    mcus = tuple(check_mcu(m) for m in mcu) if mcu else MCUS
    backends = tuple(check_backend(b) for b in backend) if backend else None
    _chosen, model = pick_seed(quantized, seed)
    rows = estimate_on([model], not (quiet or as_json), "estimating", data=data, cmsis_nn=cmsis_nn, mcus=mcus,
                       backends=backends, layers=layers, require_fit=bool(mcu))
    if as_json:
        print_json(rows)
        return
    out(f"{model.model} int8 ({model.scheme}); cycles include the flash wait states; measured = firmware run in "
        "unicorn, else modelled (see `tinydrive targets constants`)")
    out(f"{'mcu':10s} {'backend':14s} {'how':9s} {'cycles':>10s} {'ms':>8s} {'uJ':>8s} {'MAC/cyc':>8s} "
        f"{'ROM B':>8s} {'RAM B':>8s}")
    for row in rows:
        out(_estimate_line(row))


def _estimate_line(row: dict) -> str:
    if "stage" in row:
        return (f"{'':10s}   {row['stage']:10s} {row['kind']:14s} core {row['core_cycles']:>9d} wait "
                f"{row['wait_cycles']:>7d} MACs {row['macs']:>7d} MAC/cycle {row['macs_per_cycle']:.3f}")
    return (f"{row['mcu']:10s} {row['backend']:14s} {'measured' if row['measured'] else 'modelled':9s} "
            f"{row['cycles']:>10d} {row['latency_ms']:>8.3f} {row['energy_uj']:>8.2f} {row['macs_per_cycle']:>8.3f} "
            f"{_fmt(row['rom_bytes'], '>8d')} {_fmt(row['ram_bytes'], '>8d')}")


@app.command("constants")
def targets_constants(
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    as_json: bool = json_option(),
) -> None:
    """Every constant of the latency and energy models with its kind and source (calibrated ones measured now)."""
    from tinydrive.targets.constants import constants
    from tinydrive.targets.estimate import calibrate

    table = constants() + list(calibrate(str(cmsis_nn) if cmsis_nn else None).values())
    if as_json:
        print_json([c.to_json() for c in table])
        return
    for c in table:
        out(f"{c.name:38s} {c.value:>14.6g} {c.unit:18s} {c.kind:10s} {c.source}")


@app.command("check-paper")
def targets_check_paper(
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    quiet: bool = quiet_option(),
    as_json: bool = json_option(),
) -> None:
    """Every deployment figure the paper states, ours beside it (ours / paper; calibration figures apart)."""
    from tinydrive.targets.cva_c import cva_k64f_ms
    from tinydrive.targets.estimate import estimate_shown
    from tinydrive.targets.paper import TOLERANCE, check_paper, reference_models

    rows = estimate_shown(reference_models(), not (quiet or as_json), "measuring",
                          cmsis_nn=str(cmsis_nn) if cmsis_nn else None)
    result = check_paper(rows, cva_ms=cva_k64f_ms())
    if as_json:
        print_json([r.to_json() for r in result])
        return
    out(f"{'figure':62s} {'paper':>8s} {'ours':>9s} {'ours/paper':>10s}  verdict")
    for r in result:
        verdict = "calibration (not a check)" if r.calibration else (
            ("ok" if r.within else "OUTSIDE") + (" (bound)" if r.bound == "upper" else f" (+-{TOLERANCE:.0%})"))
        out(f"{r.figure:62s} {r.paper:>8.2f} {r.ours:>9.3f} {r.ratio:>10.2f}  {verdict}  [{r.unit}; {r.how}]")


@app.command("pareto")
def targets_pareto(
    runs: list[Path] = typer.Argument(..., metavar="RUN_OR_Q...", help="Quantized runs (or .int8.safetensors), or "
                                      "float runs (quantized here, tflite scheme, on the training split of --data)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Output directory: pareto.png and pareto.csv."),
    data: Optional[Path] = typer.Option(None, "--data", "-d", help="Dset-1.0 (its test split gives the accuracy; "
                                        "default: the published one)."),
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    quiet: bool = quiet_option(),
) -> None:
    """The paper's Fig. 4: accuracy vs latency per target and backend, balloon area = energy; the Pareto front."""
    from tinydrive.targets.pareto import pareto_figure

    points, csv_path, png_path = pareto_figure(runs, out_dir, data, cmsis_nn, progress=not quiet)
    front = [p for p in points if p["on_front"]]
    out(f"{len(points)} points ({len(runs)} models x target/backend pairs); the Pareto front: "
        + ", ".join(f"{p['model']} {p['scheme']} {p['mcu']} {p['backend']} ({p['latency_ms']:.3f} ms, "
                    f"{100 * p['accuracy']:.1f} %)" for p in front))
    out(f"wrote {png_path} and {csv_path}")
