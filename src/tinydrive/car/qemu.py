"""The paper's two-processor car as firmware on two emulated boards, driving the simulated track in lockstep.

The car (paper Sec. III-C/D): the controller (``controller.elf``, :mod:`tinydrive.car.firmware`) runs the
expert with its auto-exposure on Cam-CVA and drives; the accelerator (``accelerator.elf``,
:mod:`tinydrive.targets.accelerator`) runs the int8 student on Cam-VNN and sends every result to the
controller over their UART cable. Each boots on QEMU's ``mps2-an386``; their UARTs are UNIX sockets::

    world --LINE (Cam-VNN, published table)--> accelerator UART0
    accelerator UART1 <--cable (or the faulty relay)--> controller UART1
    world --LINE (Cam-CVA, Cam-VNN raw)--> controller UART0 --COMMAND--> world
    PC <--SAMPLE, model update replies-- controller UART2 <--model updates-- PC

:class:`QemuCar` boots the pair and pushes the student over the link (PC -> controller -> accelerator).
:class:`QemuDrive` is the world around it, with the in-process drives' interface
(:class:`~tinydrive.car.drive.ExpertDrive`: ``reset()``, ``step()``, ``DriveStep``), so that
:func:`~tinydrive.car.testdrive.drive_laps` and the loop drive the emulated car as they drive the
in-process one. Each step it renders both cameras (Cam-CVA at the exposure the controller last
commanded), sends the lines, waits for the controller's COMMAND and moves the car by it: its aim (the
world's pure pursuit and the vehicle's sway), its state (the speed zones) and the next exposure. Only the
world's own knowledge (the true state, the light, whether the car is off the track) is added to the
SAMPLEs the controller sends.
"""

from __future__ import annotations

import contextlib
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tinydrive.car.drive import DriveStep
from tinydrive.car.firmware import ControllerFirmware, ControllerSettings, build_controller
from tinydrive.data.lut import apply_published_lut
from tinydrive.errors import CarError, LinkError
from tinydrive.link import REASONS, Command, ControllerStatus, Error, GetStatus, Line, Sample
from tinydrive.link.image import model_image
from tinydrive.link.messages import CAMERA_EXPERT, CAMERA_SESSION_START, CAMERA_STUDENT, CAMERA_WHITE
from tinydrive.link.relay import Relay
from tinydrive.link.transport import Endpoint, open_endpoint, open_port
from tinydrive.link.update import UpdateConfig, UpdateResult, get_status, send_model
from tinydrive.sim.world import Frame, VectorWorld
from tinydrive.targets.accelerator import AcceleratorFirmware, Board, build_accelerator


@dataclass
class ReceivedSample:
    """A SAMPLE from the controller with what only the world knows about its frame."""

    sample: Sample
    step: int
    truth: int
    light_dn_per_ms: float
    off_track: bool
    line_as_shown: bool = True  # its pixels are the frame's Cam-VNN line through the published table


@dataclass
class CarCounts:
    """What the world saw of the car: COMMANDs, SAMPLEs, the controller's ERRORs, and the link's verdicts on
    the world's and the PC's side (by reason)."""

    commands: int = 0
    samples: int = 0
    errors: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"commands": self.commands, "samples": self.samples, "errors": list(self.errors)}


class _Tee:
    """A port that keeps a copy of every byte written to it and read from it."""

    def __init__(self, port) -> None:
        self._port, self.written, self.read_bytes = port, bytearray(), bytearray()

    def write(self, data: bytes) -> int:
        self.written += data
        return self._port.write(data)

    def read(self, n: int = 1) -> bytes:
        data = self._port.read(n)
        self.read_bytes += data
        return data

    def __getattr__(self, name: str):
        return getattr(self._port, name)


class QemuCar:
    """The two boards booted, wired and given the student; a context manager.

    Args:
        model: the int8 student (:class:`~tinydrive.quant.model.QuantModel`), pushed to the accelerator
            over the link as ``version`` (PC -> controller -> accelerator).
        settings: what the controller is built for (:class:`~tinydrive.car.firmware.ControllerSettings`).
        folder: where the firmware is built and the sockets live (a temporary folder by default).
        link_faults: the fault rate of the cable between accelerator and controller (a
            :class:`~tinydrive.link.relay.Relay`; 0: a clean cable, QEMU to QEMU).
        timeout_s: how long a COMMAND may take before the controller counts as hung.
        record: keep every byte the controller's world and PC links carried (:meth:`recorded`), for
            example to replay the drive's stream into a board image (:mod:`tinydrive.car.boards`).

    Raises (on entering):
        TargetError: no cross compiler or QEMU, or a board did not boot.
        CarError: the accelerator refused the model.
    """

    def __init__(self, model, settings: ControllerSettings | None = None, folder: str | Path | None = None,
                 link_faults: float = 0.0, fault_seed: int = 0, version: int = 1, timeout_s: float = 20.0,
                 record: bool = False) -> None:
        self.model, self.settings = model, settings or ControllerSettings()
        self.link_faults, self.fault_seed, self.version, self.timeout_s = link_faults, fault_seed, version, timeout_s
        self._temporary = None if folder is not None else tempfile.TemporaryDirectory(prefix="tinydrive-car-")
        self.folder = Path(folder if folder is not None else self._temporary.name)
        self.accelerator: Board | None = None
        self.controller: Board | None = None
        self.relay: Relay | None = None
        self.endpoints: dict[str, Endpoint] = {}
        self.transfers: list[UpdateResult] = []
        self.frame_id = 0  # the cameras' frame counter: it runs on across sessions, as on a car
        self.record = record

    def build(self) -> tuple[AcceleratorFirmware, ControllerFirmware]:
        """Build both firmwares (``folder/accelerator``, ``folder/controller``)."""
        accelerator = build_accelerator(self.model.model, self.folder / "accelerator", car=True)
        controller = build_controller(self.settings, self.folder / "controller")
        return accelerator, controller

    def __enter__(self) -> "QemuCar":
        accelerator, controller = self.build()
        try:
            self.accelerator = Board(accelerator, self.folder / "accelerator" / "uarts", uarts=2,
                                     name="accelerator").__enter__()
            if self.link_faults > 0:
                self.controller = Board(controller, self.folder / "controller" / "uarts", uarts=3,
                                        name="controller").__enter__()
                self.relay = Relay(open_port(self.accelerator.url(1)), open_port(self.controller.url(1)),
                                   rate=self.link_faults, seed=self.fault_seed).start()
            else:  # a clean cable: the controller's UART1 plugged into the accelerator's
                self.controller = Board(controller, self.folder / "controller" / "uarts", uarts=3,
                                        connect={1: self.accelerator.socket(1)}, name="controller").__enter__()
            self.endpoints = {"world": open_endpoint(self.controller.url(0)),
                              "camera": open_endpoint(self.accelerator.url(0)),
                              "pc": open_endpoint(self.controller.url(2))}
            for name, endpoint in self.endpoints.items():
                endpoint.name = f"{name} link"
                if self.record:
                    endpoint.port = _Tee(endpoint.port)
            self.push(self.model, self.version)
        except BaseException:
            self.__exit__()
            raise
        return self

    def push(self, model, version: int) -> UpdateResult:
        """Send ``model`` to the accelerator as ``version`` over the PC's link (the controller relays it).

        Raises:
            CarError: the accelerator refused it, or nothing answered (the reason).
        """
        try:
            result = send_model(self.endpoints["pc"], model_image(model), version=version,
                                config=UpdateConfig(timeout_s=1.0, begin_timeout_s=5.0, retries=20))
        except LinkError as exc:
            raise CarError(f"accelerator: the model update (version {version}) failed: {exc}") from None
        self.transfers.append(result)
        return result

    def recorded(self) -> dict[str, bytes]:
        """With ``record``: the bytes the world sent the controller (``world_in``), and those the controller
        sent the world (``world_out``) and the PC (``pc_out``), so far."""
        if not self.record:
            raise CarError("the car was not started with record=True")
        world, pc = self.endpoints["world"].port, self.endpoints["pc"].port
        return {"world_in": bytes(world.written), "world_out": bytes(world.read_bytes), "pc_out": bytes(pc.read_bytes)}

    def status(self):
        """The accelerator's STATUS (active slot and version), asked over the PC's link."""
        return get_status(self.endpoints["pc"], 5.0, 3)

    def controller_status(self) -> dict[str, Any]:
        """The controller's own counters (its CONTROLLER_STATUS, asked on the world link), JSON-ready: the
        frames it lost to its watchdog, the late predictions, and its decoders' refusals by reason.

        Raises:
            CarError: the controller did not answer.
        """
        return self._counters("world", "controller")

    def accelerator_counters(self) -> dict[str, Any]:
        """The accelerator's own counters (asked on its camera link; CONTROLLER_STATUS's layout): lines,
        predictions, uptime, and the frames its two decoders (the camera's, the cable's) refused by reason.

        Raises:
            CarError: the accelerator did not answer.
        """
        counters = self._counters("camera", "accelerator")
        for name in ("frames_lost", "predictions_late", "samples", "relayed"):
            counters.pop(name)
        return counters

    def _counters(self, endpoint: str, processor: str) -> dict[str, Any]:
        try:
            status = self.endpoints[endpoint].request(GetStatus(), (ControllerStatus,), timeout_s=2.0, retries=3)
        except LinkError as exc:
            raise CarError(f"{processor}: {exc}") from None
        return {"lines": status.lines, "predictions": status.predictions, "frames_lost": status.frames_lost,
                "predictions_late": status.predictions_late, "samples": status.samples, "relayed": status.relayed,
                "uptime_ms": status.uptime_ms, "frames_ok": status.frames_ok,
                "rejected": dict(zip(REASONS, status.rejected))}

    def check_alive(self) -> None:
        """Raise :class:`CarError` naming the processor whose QEMU has stopped, if one has."""
        for board in (self.controller, self.accelerator):
            if board is not None and not board.alive():
                raise CarError(f"{board.name}: QEMU stopped (status {board.process.returncode}): the firmware "
                               "exited or faulted")
        if self.relay is not None and self.relay.error:
            raise CarError(f"the cable between accelerator and controller failed: {self.relay.error}")

    def __exit__(self, *_exc) -> None:
        for endpoint in self.endpoints.values():
            try:
                endpoint.close()
            except Exception:  # closing a socket QEMU already closed
                pass
        if self.relay is not None:
            self.relay.stop()
        for board in (self.controller, self.accelerator):
            if board is not None:
                board.__exit__()
        if self._temporary is not None:
            self._temporary.cleanup()


class QemuDrive:
    """The world around one emulated car, with the in-process drives' interface (see the module docstring).

    ``world`` has one car. The controller's driver decides what is sent: when the student drives, both
    cameras every frame; when the expert drives, Cam-VNN only at the frames a sample may be taken (every
    ``settings.stride``-th).
    """

    def __init__(self, car: QemuCar, world: VectorWorld) -> None:
        if world.num_cars != 1:
            raise CarError(f"the emulated car is one car: a world of {world.num_cars}")
        self.car, self.world = car, world
        self.settings = car.settings
        self.config = self.settings.drive
        self.step_count = 0
        self.counts = CarCounts()
        self.samples: list[ReceivedSample] = []
        self.commands: list[Command] = []
        self._frames: dict[int, tuple[int, Frame]] = {}
        self._pending: Command | None = None

    @property
    def frame_id(self) -> int:
        """The cameras' frame counter (the car's: it runs on across sessions)."""
        return self.car.frame_id

    @frame_id.setter
    def frame_id(self, value: int) -> None:
        self.car.frame_id = value

    # -- the link ---------------------------------------------------------------------------------------------

    def _line(self, endpoint: str, camera: int, exposure_ms: float, pixels: np.ndarray) -> None:
        line = Line(frame_id=self.frame_id, camera=camera, exposure_ms=float(exposure_ms),
                    pixels=np.ascontiguousarray(pixels, dtype=np.uint8).tobytes())
        with self._link(endpoint):
            self.car.endpoints[endpoint].send(line)

    @contextlib.contextmanager
    def _link(self, endpoint: str):
        """A failed read or write on ``endpoint``'s socket as a :class:`CarError` naming its processor."""
        try:
            yield
        except LinkError as exc:
            self.car.check_alive()
            processor = "accelerator" if endpoint == "camera" else "controller"
            raise CarError(f"{processor}: {exc}") from None

    def _command(self) -> Command:
        """The controller's COMMAND for the current frame id, and every SAMPLE it sent before it."""
        wanted = self.frame_id
        endpoint = self.car.endpoints["world"]
        deadline = time.monotonic() + self.car.timeout_s
        while True:
            with self._link("world"):
                frames = endpoint.receive(0.2, until=lambda f: isinstance(f.message, Command)
                                          and f.message.frame_id == wanted)
            for frame in frames:
                if isinstance(frame.message, Command) and frame.message.frame_id == wanted:
                    self.counts.commands += 1
                    self._drain_pc()
                    return frame.message
            self._drain_pc()
            self.car.check_alive()
            if time.monotonic() > deadline:
                raise CarError(f"controller: no COMMAND for frame {wanted} within {self.car.timeout_s:g} s (the "
                               "firmware hung)")

    def _drain_pc(self) -> None:
        """Take the SAMPLEs (and ERRORs) waiting on the PC link. The controller sends a frame's SAMPLE before its
        COMMAND, so once the COMMAND is here the SAMPLE's bytes are in the socket: nothing is waited for."""
        endpoint = self.car.endpoints["pc"]
        frames = []
        with self._link("pc"):
            while endpoint.port.in_waiting:
                frames += endpoint.receive(0.0)
        for frame in frames:
            message = frame.message
            if isinstance(message, Sample):
                self._received(message)
            elif isinstance(message, Error):
                self.counts.errors.append(message.text)
                raise CarError(f"controller: {message.text}")

    def _received(self, sample: Sample) -> None:
        known = self._frames.get(sample.frame_id)
        if known is None:
            raise CarError(f"controller: a SAMPLE of frame {sample.frame_id}, which the world never showed it")
        t, frame = known
        self.counts.samples += 1
        shown = apply_published_lut(frame.student[0]).tobytes()
        self.samples.append(ReceivedSample(sample=sample, step=t, truth=int(frame.truth[0]),
                                           light_dn_per_ms=float(frame.light_dn_per_ms[0]),
                                           off_track=bool(frame.off_track[0]), line_as_shown=sample.pixels == shown))

    # -- the drive --------------------------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> DriveStep:
        """A new session: the car at the start, its exposure settled (the world steering), the white target
        shown to both cameras; return the first step."""
        world, cfg = self.world, self.config
        frame = world.reset(seed)
        world.expert_exposure_ms[:] = np.float32(cfg.exposure.initial_ms)
        frame = world.observe()
        start = CAMERA_SESSION_START
        for _ in range(cfg.settle_frames):
            self.frame_id += 1
            self._line("world", CAMERA_EXPERT | start, frame.expert_exposure_ms[0], frame.expert[0])
            start = 0
            command = self._command()
            frame = world.step(expert_exposure_ms=np.float32(command.exposure_ms))
        for line in world.calibration_lines(cfg.calibration_frames)[:, 0]:
            self.frame_id += 1
            self._line("world", CAMERA_EXPERT | CAMERA_WHITE | start, world.expert_exposure_ms[0], line)
            start = 0
        if self.settings.driver == "student":
            for line in world.calibration_lines(cfg.calibration_frames, camera="student")[:, 0]:
                self.frame_id += 1
                self._line("world", CAMERA_STUDENT | CAMERA_WHITE, world.student_exposure_ms[0], line)
        self.step_count = 0
        return self._analyse(frame)

    def _analyse(self, frame: Frame) -> DriveStep:
        self.frame_id += 1
        t = self.step_count
        self._frames[self.frame_id] = (t, frame)
        if self.settings.driver == "student" or t % self.settings.stride == 0:
            self._line("camera", CAMERA_STUDENT, frame.student_exposure_ms[0], apply_published_lut(frame.student[0]))
            self._line("world", CAMERA_STUDENT, frame.student_exposure_ms[0], frame.student[0])
        self._line("world", CAMERA_EXPERT, frame.expert_exposure_ms[0], frame.expert[0])
        command = self._command()
        self._pending = command
        self.commands.append(command)
        state = np.array([command.state], dtype=np.int64)
        centre = np.array([command.aim_px if command.aim_known else math.nan])
        step = DriveStep(frame=frame, expert_state=state, expert_centre_px=centre)
        if self.settings.driver == "student":
            step.student_state = state
            step.expert_drives = np.zeros(1, dtype=bool)
        return step

    def step(self) -> DriveStep:
        """Move the car by the last COMMAND and return the next step."""
        command = self._pending
        aim = np.array([command.aim_px if command.aim_known else math.nan])
        frame = self.world.step(line_centre_px=aim, states=np.array([command.state]),
                                expert_exposure_ms=np.array([command.exposure_ms], dtype=np.float32))
        self.step_count += 1
        # the frames a SAMPLE can still name: the last few hundred (a SAMPLE comes before its frame's COMMAND)
        for old in [k for k in self._frames if k < self.frame_id - 256]:
            del self._frames[old]
        return self._analyse(frame)



def record_steps(world: VectorWorld) -> list[tuple[int, float | None, float]]:
    """Make ``world`` log what each of its steps is given, as ``(state, aim or None, next exposure)`` of
    its first car (a command, in the in-process car's terms); return the (growing) log. The steps the
    world takes while the exposure settles (no state, no aim) are not logged."""
    log: list[tuple[int, float | None, float]] = []
    step = world.step

    def logged(line_centre_px=None, states=None, expert_exposure_ms=None):
        if states is not None:
            aim = float(np.asarray(line_centre_px, dtype=np.float64)[0])
            log.append((int(np.asarray(states)[0]), None if math.isnan(aim) else aim,
                        float(np.asarray(expert_exposure_ms, dtype=np.float32).reshape(-1)[0])))
        return step(line_centre_px=line_centre_px, states=states, expert_exposure_ms=expert_exposure_ms)

    world.step = logged
    return log


def command_log(commands: list[Command]) -> list[tuple[int, float | None, float]]:
    """The COMMANDs in :func:`record_steps`' terms (the settling ones left out: they carry no aim)."""
    return [(c.state, c.aim_px if c.aim_known else None, float(np.float32(c.exposure_ms))) for c in commands]


__all__ = ["CarCounts", "QemuCar", "QemuDrive", "ReceivedSample", "command_log", "record_steps"]
