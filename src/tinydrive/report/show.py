"""What the car sees: the track map with its path, and a waterfall of both cameras.

``tinydrive sim show`` drives one car with the expert for a while and draws:

* the circuit (floor map) with the car's path coloured by the true state;
* the waterfall of Cam-VNN (fixed exposure, the student's view) and of
  Cam-CVA (auto-exposure, the expert's view): one line per frame, time
  running down;
* beside each frame the true state and the expert's state as colour bars,
  and the expert camera's exposure.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tinydrive.errors import StorageError
from tinydrive.car.drive import DriveConfig, ExpertDrive
from tinydrive.sim.track import BLACK, FLOOR, WHITE
from tinydrive.sim.world import VectorWorld, WorldConfig
from tinydrive.states import NUM_STATES, STATES, display_name
from tinydrive.storage import check_output_path, write_atomic
from tinydrive.validate import check_int, check_seed

#: The longest drive drawn (frames of 5 ms: 10 minutes); the picture keeps every frame.
MAX_FRAMES = 120_000

#: One colour per state, in STATES order.
STATE_COLOURS = ("#1f77b4", "#d62728", "#9467bd", "#2ca02c", "#ff7f0e", "#8c564b", "#7f7f7f")


@dataclass(frozen=True)
class ShowConfig:
    """What to record for the picture."""

    frames: int = 3000
    seed: int = 0
    world: WorldConfig = field(default_factory=WorldConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)

    def __post_init__(self) -> None:
        check_int(self.frames, "frames", 10, MAX_FRAMES)
        check_seed(self.seed, "seed")


def figure_path(out: str | Path) -> Path:
    """Return the file a figure for ``out`` is written to: ``out``, with ``.png`` added when it has no suffix.

    Raises:
        StorageError: ``out`` is a folder, lies under a file, or has a suffix
            matplotlib cannot write (the message lists those it can).
    """
    from matplotlib.backend_bases import FigureCanvasBase

    out = Path(out)
    if out.is_dir():
        raise StorageError(f"--out {out}: is a folder; expected a file name such as {out / 'sim-show.png'}")
    if not out.suffix:
        out = out.with_name(out.name + ".png")
    formats = FigureCanvasBase.get_supported_filetypes()
    if out.suffix[1:].lower() not in formats:
        raise StorageError(f"--out {out}: unknown picture format {out.suffix!r}; expected one of "
                           f"{', '.join('.' + f for f in sorted(formats))}")
    check_output_path(out.parent)
    return out


@dataclass
class Recording:
    """One car's drive: per frame both lines, the states, the pose and the exposure."""

    student: np.ndarray
    expert: np.ndarray
    truth: np.ndarray
    expert_state: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    expert_exposure_ms: np.ndarray
    student_exposure_ms: float
    frame_period_ms: float


def record(config: ShowConfig) -> tuple[Recording, VectorWorld]:
    """Drive one car with the expert for ``config.frames`` frames and keep everything."""
    world = VectorWorld(1, config.world, seed=config.seed)
    drive = ExpertDrive(world, config.drive)
    step = drive.reset()
    keys = ("student", "expert", "truth", "expert_state", "x_m", "y_m", "expert_exposure_ms")
    cols: dict[str, list] = {k: [] for k in keys}
    for _ in range(config.frames):
        f = step.frame
        cols["student"].append(f.student[0])
        cols["expert"].append(f.expert[0])
        cols["truth"].append(f.truth[0])
        cols["expert_state"].append(step.expert_state[0])
        cols["x_m"].append(f.x_m[0])
        cols["y_m"].append(f.y_m[0])
        cols["expert_exposure_ms"].append(f.expert_exposure_ms[0])
        step = drive.step()
    arrays = {k: np.asarray(v) for k, v in cols.items()}
    return Recording(**arrays, student_exposure_ms=float(config.world.student_exposure_ms),
                     frame_period_ms=config.world.vehicle.frame_period_ms), world


def draw(rec: Recording, world: VectorWorld, title: str | None = None):
    """Return a matplotlib figure of the map, path and both waterfalls."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    circuit = world.circuit
    cmap = ListedColormap(STATE_COLOURS)
    fig = plt.figure(figsize=(15, 8), constrained_layout=True)
    grid = fig.add_gridspec(1, 6, width_ratios=[5, 3, 0.25, 0.25, 3, 0.8])
    ax_map = fig.add_subplot(grid[0])
    step = max(1, int(round(0.01 / circuit.resolution_m)))
    floor = circuit.floor_map[::step, ::step]
    shade = np.zeros(floor.shape, dtype=np.float32)
    shade[floor == FLOOR] = 0.45
    shade[floor == WHITE] = 1.0
    shade[floor == BLACK] = 0.05
    x0, y0, x1, y1 = circuit.extent
    ax_map.imshow(shade, origin="lower", extent=(x0, x1, y0, y1), cmap="gray", vmin=0, vmax=1)
    ax_map.scatter(rec.x_m, rec.y_m, c=rec.truth, cmap=cmap, vmin=-0.5, vmax=NUM_STATES - 0.5, s=2)
    ax_map.plot(rec.x_m[0], rec.y_m[0], "k^", ms=8)
    ax_map.set_title(f"{circuit.name}: {circuit.length_m:.1f} m lap; path coloured by true state")
    ax_map.set_xlabel("x (m)")
    ax_map.set_ylabel("y (m)")
    t_s = np.arange(len(rec.truth)) * rec.frame_period_ms * 1e-3
    extent = (-0.5, rec.student.shape[1] - 0.5, t_s[-1], t_s[0])
    ax_s = fig.add_subplot(grid[1])
    ax_s.imshow(rec.student, aspect="auto", cmap="gray", vmin=0, vmax=255, extent=extent, interpolation="nearest")
    ax_s.set_title(f"Cam-VNN ({rec.student_exposure_ms:g} ms)")
    ax_s.set_xlabel("pixel")
    ax_s.set_ylabel("time (s)")
    for k, (label, states) in enumerate((("truth", rec.truth), ("expert", rec.expert_state))):
        ax = fig.add_subplot(grid[2 + k], sharey=ax_s)
        ax.imshow(states[:, None], aspect="auto", cmap=cmap, vmin=-0.5, vmax=NUM_STATES - 0.5,
                  extent=(0, 1, t_s[-1], t_s[0]), interpolation="nearest")
        ax.set_xticks([])
        ax.set_title(label, fontsize=8, rotation=90)
        ax.tick_params(labelleft=False)
    ax_e = fig.add_subplot(grid[4], sharey=ax_s)
    ax_e.imshow(rec.expert, aspect="auto", cmap="gray", vmin=0, vmax=255, extent=extent, interpolation="nearest")
    agree = float(np.mean(rec.truth == rec.expert_state))
    ax_e.set_title(f"Cam-CVA (auto-exposure), expert agrees on {100 * agree:.1f} %")
    ax_e.set_xlabel("pixel")
    ax_e.tick_params(labelleft=False)
    ax_x = fig.add_subplot(grid[5], sharey=ax_s)
    ax_x.plot(rec.expert_exposure_ms, t_s, color="k", lw=0.8)
    ax_x.set_xlabel("Cam-CVA\nexposure (ms)")
    ax_x.tick_params(labelleft=False)
    handles = [Patch(color=STATE_COLOURS[i], label=display_name(STATES[i])) for i in range(NUM_STATES)]
    ax_map.legend(handles=handles, loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def show(config: ShowConfig, out: str | Path | None = None) -> Path | None:
    """Record a drive and draw it; save to ``out`` or open a window. Returns the file really written.

    ``out`` without a suffix gets ``.png``; its suffix chooses the format.

    Raises:
        StorageError: see :func:`figure_path` (checked before anything is simulated), or the disk
            refuses the file.
    """
    import io

    target = figure_path(out) if out is not None else None
    rec, world = record(config)
    fig = draw(rec, world)
    if target is not None:
        buffer = io.BytesIO()
        fig.savefig(buffer, dpi=110, format=target.suffix[1:].lower())
        return write_atomic(target, buffer.getvalue())
    import matplotlib.pyplot as plt

    plt.show()
    return None
