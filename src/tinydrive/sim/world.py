"""The vectorized track world: many cars on one circuit, two cameras each, as numpy arrays.

Per frame and car the world renders the scan line once (floor map lookup at
4 points per pixel, box + PSF optics, vignetting, illumination) and reads it
out through two sensors on the same view, as in the paper:

* **Cam-VNN** (``student``): fixed short exposure (1.0 ms by default), what the
  student network sees;
* **Cam-CVA** (``expert``): the exposure the caller sets each step (the
  expert's PID auto-exposure, :mod:`tinydrive.expert.exposure`), longer and
  clear.

The true state of each frame comes from the map: the state of the piece
under the centre of the scan line, followed along the chain. The world does
not know the expert; whoever drives passes the line centre it sees (and may
pass the states it recognised, for the speed-limit zones) to :meth:`step`.

Example::

    world = VectorWorld(num_cars=64, seed=0)
    frame = world.reset()
    for _ in range(1000):
        frame = world.step()            # follows the true line centre
    frame.student.shape, frame.truth.shape   # (64, 143) uint8, (64,) int
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from tinydrive.errors import ConfigError, SimError
from tinydrive.sim.camera import (
    SENSOR_PIXELS,
    CameraConfig,
    SceneRanges,
    Sensor,
    blur,
    expose,
    flicker_gain,
    ground_points,
    psf_weights,
)
from tinydrive.sim.track import BLACK, MARKING_CODES, PIECE_STATES, STRIPES, WHITE, Circuit, circuit_by_name
from tinydrive.sim.vehicle import VehicleConfig, integrate, steer_towards
from tinydrive.states import STATE_INDEX

_START = STATE_INDEX["StartSpeedLimit"]
_STRAIGHT = STATE_INDEX["Straight"]
_FINISH_CODE = MARKING_CODES["finish_line"]
#: marking code in Circuit.stripe_map -> (state, number of stripes)
_MARKINGS = {MARKING_CODES[t]: (STATE_INDEX[PIECE_STATES[t]], STRIPES[t][2]) for t in MARKING_CODES}
_MARKING_STATES = tuple(state for state, _ in _MARKINGS.values())
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)])
_CROSSING = STATE_INDEX["Crossing"]
_LEFT = STATE_INDEX["LeftTurn"]
_RIGHT = STATE_INDEX["RightTurn"]
_END = STATE_INDEX["EndSpeedLimit"]


#: The most cars one world steps at once. Measured with the expert driving (ExpertDrive, 10 steps):
#: 1,024 cars 0.36 GB resident, 4,096 cars 1.1 GB, 16,384 cars 4.3 GB and 5 s per step; a set needs
#: tens of sessions, so more than 4,096 is a typo, refused before it fills the memory.
MAX_CARS = 4096


@dataclass(frozen=True)
class WorldConfig:
    """Everything that defines a world, with defaults from the spec.

    Attributes:
        circuit: a built-in circuit name or a .yaml/.json file.
        camera: geometry, optics, sensor (both cameras alike) and, in
            ``camera.scene``, the per-session randomisation ranges.
        vehicle: dynamics, controller and frame period.
        student_exposure_ms: Cam-VNN's fixed exposure (paper: 1 ms).
        expert_exposure_ms: Cam-CVA's exposure until the caller sets another.
        start_lateral_m: std of the lateral start offset.
    """

    circuit: str = "figure-eight"
    camera: CameraConfig = field(default_factory=CameraConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    student_exposure_ms: float = 1.0
    expert_exposure_ms: float = 2.0
    start_lateral_m: float = 0.03

    @property
    def scene(self) -> SceneRanges:
        """The per-session randomisation ranges (``camera.scene``)."""
        return self.camera.scene

    def with_scene(self, scene: SceneRanges) -> "WorldConfig":
        """A copy whose camera draws its sessions from ``scene``."""
        return replace(self, camera=replace(self.camera, scene=scene))

    def __post_init__(self) -> None:
        for name in ("student_exposure_ms", "expert_exposure_ms"):
            value = getattr(self, name)
            # MLX75306 integration time 10 us - 94.4 ms (spec 3.1)
            if not 0.01 <= value <= 94.4:
                raise ConfigError(f"WorldConfig.{name} = {value!r}: expected 0.01 <= exposure <= 94.4 ms "
                                  f"(the MLX75306's integration range)")


@dataclass
class Frame:
    """One frame of every car (arrays of length N along the first axis).

    Attributes:
        student: Cam-VNN raw lines (N, 143) uint8.
        expert: Cam-CVA raw lines (N, 143) uint8.
        truth: true state index per car, from the map (see :meth:`VectorWorld._truth`).
        piece_state: the state of the piece under the centre of the scan line.
        true_centre_px: where the track centreline crosses the scan line (output pixel index).
        student_exposure_ms, expert_exposure_ms: the exposures of these frames.
        light_dn_per_ms: the light level of each car's session at this frame.
        time_s: time since reset.
        x_m, y_m, heading_rad, speed_m_s: the car's pose and speed when the frame was taken.
        piece: the piece index under the car; lap: completed laps.
        off_track: the car's centre is off the track surface.
    """

    student: np.ndarray
    expert: np.ndarray
    truth: np.ndarray
    piece_state: np.ndarray
    true_centre_px: np.ndarray
    student_exposure_ms: np.ndarray
    expert_exposure_ms: np.ndarray
    light_dn_per_ms: np.ndarray
    time_s: float
    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray
    speed_m_s: np.ndarray
    piece: np.ndarray
    lap: np.ndarray
    off_track: np.ndarray


class VectorWorld:
    """``num_cars`` independent cars (each its own recording session) on one circuit.

    All randomness comes from one ``numpy.random.Generator`` seeded by
    ``seed``; the same seed and the same sequence of calls give the same
    frames, byte for byte.
    """

    def __init__(self, num_cars: int = 1, config: WorldConfig | None = None, seed: int | None = 0,
                 circuit: Circuit | None = None):
        if not (isinstance(num_cars, (int, np.integer)) and 1 <= num_cars <= MAX_CARS):
            raise ConfigError(f"num_cars (--cars) = {num_cars!r}: expected an integer from 1 to {MAX_CARS} (each car is a "
                              f"recording session; about 0.26 MB of memory per car)")
        self.config = config or WorldConfig()
        self.circuit = circuit or circuit_by_name(self.config.circuit)
        self.num_cars = int(num_cars)
        cam = self.config.camera
        # pixels rendered beyond each end of the sensor: 2, more behind a soft lens (CameraConfig.pad_px)
        self._pad = cam.pad_px(self.config.scene)
        self._offsets = cam.sample_offsets_m(self._pad).astype(np.float32)
        self._res = self.circuit.resolution_m
        self._rows, self._cols = self.circuit.shape
        # floor map as per-cell codes that sum without carries over a pixel's
        # subsamples: white counts in the low nibble, black in the high one
        codes = np.zeros(3, dtype=np.uint8)
        codes[WHITE], codes[BLACK] = 1, 16
        self._codes = codes[self.circuit.floor_map.ravel()]
        # stripe bits per marking type at pixel resolution, for the true state
        stripe = self.circuit.stripe_map.ravel()
        self._stripe_type = (stripe >> 4).astype(np.uint8)
        self._stripe_bit = np.where(stripe > 0, np.left_shift(1, (stripe & 15).astype(np.int32) - 1), 0
                                    ).astype(np.uint8)
        x_min, y_min, _, _ = self.circuit.extent
        self._origin = (x_min, y_min)
        u = (np.arange(1, SENSOR_PIXELS + 1, dtype=np.float32) - cam.centre_px) / (SENSOR_PIXELS / 2)
        self._u = u
        self._pixel_index = np.arange(1, SENSOR_PIXELS + 1, dtype=np.float32)
        self.reset(seed)

    # ------------------------------------------------------------------ sessions

    def reset(self, seed: int | None = None) -> Frame:
        """Start new sessions: random positions on the lap, lighting, floor, sensors. Returns the first frame."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ConfigError(f"seed = {seed!r}: expected a non-negative integer")
        if seed is not None or not hasattr(self, "rng"):
            self.rng = np.random.default_rng(seed)
        rng, n, sc = self.rng, self.num_cars, self.config.scene
        circuit = self.circuit
        a = circuit.arrays
        s_lap = rng.uniform(0.0, circuit.length_m, n)
        piece = np.clip(np.searchsorted(a["cum_s"], s_lap, side="right") - 1, 0, len(circuit.pieces) - 1)
        s_local = s_lap - a["cum_s"][piece]
        lateral = self.config.start_lateral_m * rng.standard_normal(n)
        x, y, h = np.empty(n), np.empty(n), np.empty(n)
        for i in range(n):
            pose = circuit.pieces[piece[i]].pose_at(float(s_local[i]))
            x[i] = pose.x_m - lateral[i] * math.sin(pose.heading_rad)
            y[i] = pose.y_m + lateral[i] * math.cos(pose.heading_rad)
            h[i] = pose.heading_rad
        self.x, self.y, self.heading = x, y, h
        self.piece = piece.astype(np.int64)
        self.lap = np.zeros(n, dtype=np.int64)
        self.speed = np.full(n, self.config.vehicle.speed_m_s * 0.5)
        self.steer = np.zeros(n)
        self.sway = self.config.vehicle.sway_px * rng.standard_normal(n)
        self.limited = a["speed_limited"][self.piece].copy()
        self.time_s = 0.0

        def draw(span):
            return rng.uniform(span[0], span[1], n).astype(np.float32)

        self.light = draw(sc.light_dn_per_ms)
        self.floor_refl = draw(sc.floor_reflectance)
        self.tape_refl = draw(sc.tape_reflectance)
        vq, vt = draw(sc.vignetting_quad), draw(sc.vignetting_tilt)
        g1, g2 = draw(sc.gradient_linear), draw(sc.gradient_quad)
        u = self._u[None, :]
        self._static_gain = ((1.0 - vq[:, None] * u ** 2 - vt[:, None] * u) *
                             (1.0 + g1[:, None] * u + g2[:, None] * u ** 2)).astype(np.float32)
        self.psf_sigma_px = draw(sc.psf_sigma_px)
        self._psf = psf_weights(self.psf_sigma_px, self._pad)
        self.shadow_on = rng.uniform(size=n) < sc.shadow_probability
        self.shadow_depth = draw(sc.shadow_depth) * self.shadow_on
        self.shadow_sigma = draw(sc.shadow_width_px) / 2.3548
        self.shadow_centre = rng.uniform(1, SENSOR_PIXELS, n).astype(np.float32)
        self.shadow_velocity = np.zeros(n, dtype=np.float32)
        self.flicker_depth = draw(sc.flicker_depth)
        self.flicker_phase = rng.uniform(0, 2 * np.pi, n).astype(np.float32)
        cam = self.config.camera
        self.student_sensor = Sensor.draw(rng, n, cam)
        self.expert_sensor = Sensor.draw(rng, n, cam)
        self.student_exposure_ms = np.full(n, self.config.student_exposure_ms, dtype=np.float32)
        self.expert_exposure_ms = np.full(n, self.config.expert_exposure_ms, dtype=np.float32)
        # Drawn last and only when asked for, so that worlds without them keep their random stream.
        height = np.full(n, cam.height_m)
        self.lookahead_m = np.full(n, cam.lookahead_m)
        if sc.camera_height_m is not None:
            height = rng.uniform(sc.camera_height_m[0], sc.camera_height_m[1], n)
        if sc.lookahead_m is not None:
            self.lookahead_m = rng.uniform(sc.lookahead_m[0], sc.lookahead_m[1], n)
        # the ground footprint of a pixel grows with the slant distance to the scan line
        self.pixel_m = cam.pixel_m * np.hypot(height, self.lookahead_m) / cam.slant_m
        self.height_m = height
        self.spot_on = np.zeros(n, dtype=bool)
        if sc.spot_probability > 0:
            self.spot_on = rng.uniform(size=n) < sc.spot_probability
            self.spot_gain = draw(sc.spot_gain) * self.spot_on
            self.spot_sigma = draw(sc.spot_width_px) / 2.3548
            self.spot_centre = rng.uniform(1, SENSOR_PIXELS, n).astype(np.float32)
            self.spot_velocity = np.zeros(n, dtype=np.float32)
        self._draw_other_cars(rng, n, sc, cam)
        return self.observe()

    def _draw_other_cars(self, rng: np.random.Generator, n: int, sc: SceneRanges, cam: CameraConfig) -> None:
        """Each car's own roll, lateral offset, finish-line material and sensor (black level, gain, noise),
        drawn after everything else and only for the ranges given, so that a world without them keeps its
        random stream (and its frames) bit for bit."""
        self.roll_deg = np.zeros(n)
        self.offset_m = np.zeros(n)
        self._ground = None  # (ahead, left) per subsample when some car is rolled
        if sc.camera_roll_deg is not None:
            self.roll_deg = rng.uniform(sc.camera_roll_deg[0], sc.camera_roll_deg[1], n)
            ahead, left = ground_points(self.height_m, self.lookahead_m, self.roll_deg,
                                        cam.focal_plane_m(self._pad), cam.focal_mm)
            self._ground = (ahead.astype(np.float32), left.astype(np.float32))
        if sc.camera_offset_m is not None:
            self.offset_m = rng.uniform(sc.camera_offset_m[0], sc.camera_offset_m[1], n)
        if sc.psf_edge_sigma_px is not None:  # a PSF per pixel, growing as u^2 towards the ends of the line
            edge = rng.uniform(sc.psf_edge_sigma_px[0], sc.psf_edge_sigma_px[1], n).astype(np.float32)
            sigma = self.psf_sigma_px[:, None] + (edge - self.psf_sigma_px)[:, None] * self._u[None, :] ** 2
            self._psf = psf_weights(sigma.ravel(), self._pad).reshape(n, SENSOR_PIXELS, 2 * self._pad + 1)
        self.patch_on = np.zeros(n, dtype=bool)
        if sc.floor_patch_probability > 0:
            self.patch_on = rng.uniform(size=n) < sc.floor_patch_probability
            self.patch_refl = rng.uniform(sc.floor_patch_reflectance[0], sc.floor_patch_reflectance[1], n
                                          ).astype(np.float32)
            self.patch_half_px = rng.uniform(sc.floor_patch_width_px[0], sc.floor_patch_width_px[1], n
                                             ).astype(np.float32) / 2
            self.patch_centre = rng.uniform(1, SENSOR_PIXELS, n).astype(np.float32)
            self.patch_velocity = np.zeros(n, dtype=np.float32)
        self.marking_offset_m = None
        if sc.marking_offset_m is not None:
            self.marking_offset_m = rng.uniform(sc.marking_offset_m[0], sc.marking_offset_m[1], n)
        self.finish_refl = None
        if sc.finish_reflectance is not None:
            self.finish_refl = rng.uniform(sc.finish_reflectance[0], sc.finish_reflectance[1], (n, 2)
                                           ).astype(np.float32)
        per_car = {}
        for name, attr in (("black_level_dn", "black_dn"), ("sensor_gain", "analog_gain"),
                           ("read_noise_dn", "read_noise_dn"), ("gain_dn_per_e", "gain_dn_per_e")):
            span = getattr(sc, name)
            if span is not None:
                per_car[attr] = rng.uniform(span[0], span[1], n).astype(np.float32)
        # both cameras of a car are the same model on the same mounting: they share these
        for sensor in (self.student_sensor, self.expert_sensor):
            for attr, values in per_car.items():
                setattr(sensor, attr, values)
        self.neighbour_shift_m = None
        if sc.neighbour_probability > 0:  # another track laid parallel, its centreline this far to the left
            on = rng.uniform(size=n) < sc.neighbour_probability
            gap = rng.uniform(sc.neighbour_gap_m[0], sc.neighbour_gap_m[1], n)
            side = np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)
            self.neighbour_shift_m = np.where(on, side * (self.circuit.track_width_m + gap), 0.0)

    def place_on_track(self, cars: np.ndarray) -> None:
        """Put the cars of the boolean mask ``cars`` back on the centreline at the start of their current piece.

        What a marshal does when a car leaves the track during a test drive:
        heading along the piece, wheels straight, the aim's sway reset;
        speed, lap count, light and sensors are left as they are. Draws no
        random numbers.
        """
        cars = np.asarray(cars, dtype=bool)
        if cars.shape != (self.num_cars,):
            raise SimError(f"cars has shape {cars.shape}: expected ({self.num_cars},), one flag per car")
        for i in np.flatnonzero(cars):
            pose = self.circuit.pieces[int(self.piece[i])].start
            self.x[i], self.y[i], self.heading[i] = pose.x_m, pose.y_m, pose.heading_rad
        self.steer = np.where(cars, 0.0, self.steer)
        self.sway = np.where(cars, 0.0, self.sway)

    # ------------------------------------------------------------------ rendering

    def _scan_centre(self) -> tuple[np.ndarray, np.ndarray]:
        """Floor coordinates (m) of each car's image centre on the floor: ``lookahead_m`` ahead of the lens,
        beside the car's axis by the camera's lateral offset."""
        la = self.lookahead_m
        c, s = np.cos(self.heading), np.sin(self.heading)
        px, py = self.x + la * c, self.y + la * s
        if np.any(self.offset_m):
            px, py = px - self.offset_m * s, py + self.offset_m * c
        return px, py

    def _scan_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Floor-map cell coordinates (col, row) of every subsample of every car's scan line."""
        c, s = np.cos(self.heading), np.sin(self.heading)
        x0, y0 = self._origin
        if self._ground is not None:  # rolled cameras: a slanted, unevenly spaced line (ground_points)
            ahead, left = self._ground
            left = left + self.offset_m[:, None].astype(np.float32)
            cf, sf = c[:, None].astype(np.float32), s[:, None].astype(np.float32)
            col = ((self.x - x0) / self._res).astype(np.float32)[:, None] + (ahead * cf - left * sf) / self._res
            row = ((self.y - y0) / self._res).astype(np.float32)[:, None] + (ahead * sf + left * cf) / self._res
            return col, row
        base_x, base_y = self._scan_centre()
        base_c = ((base_x - x0) / self._res).astype(np.float32)
        base_r = ((base_y - y0) / self._res).astype(np.float32)
        scale = self.pixel_m / self.config.camera.pixel_m  # this car's mounting against the nominal one
        step_c = (-s * scale / self._res).astype(np.float32)
        step_r = (c * scale / self._res).astype(np.float32)
        col = base_c[:, None] + step_c[:, None] * self._offsets[None, :]
        row = base_r[:, None] + step_r[:, None] * self._offsets[None, :]
        return col, row

    def render_irradiance(self, uniform_white: bool = False) -> np.ndarray:
        """Relative irradiance on each car's pixels (N, 142), 1.0 = white at the centre, before exposure.

        With ``uniform_white`` the camera looks at a uniform white target (for
        the expert's flat-field calibration) under the same optics and light,
        without the passing shadows (one calibrates in steady light).
        """
        n, pad = self.num_cars, self._pad
        k = self.config.camera.subsamples
        if uniform_white:
            scene = np.ones((n, SENSOR_PIXELS + 2 * pad), dtype=np.float32)
        else:
            col, row = self._scan_points()
            ci = col.astype(np.int32)
            ri = row.astype(np.int32)
            # points outside the map read floor; the map has a 1 m margin so this is rare
            np.clip(ci, 0, self._cols - 1, out=ci)
            np.clip(ri, 0, self._rows - 1, out=ri)
            ri *= np.int32(self._cols)
            ri += ci
            codes = np.take(self._codes, ri)
            stripes_at = ri  # the cells where the markings' stripes are looked up
            if self.marking_offset_m is not None:
                codes, stripes_at = self._offset_markings(col, row, ri)
            own = codes  # the car's own track: what the true state is read from
            if self.neighbour_shift_m is not None:
                codes = self._with_neighbour(col, row, codes)
            if self.finish_refl is None and self.marking_offset_m is None:
                centres = stripes_at.reshape(n, SENSOR_PIXELS + 2 * pad, k)[:, pad:-pad, k // 2]
                self._last_stripe_type = np.take(self._stripe_type, centres)
                self._last_stripe_bit = np.take(self._stripe_bit, centres)
            else:  # the padded pixels' stripes too: they are drawn in the finish stripes' own material
                centres = stripes_at.reshape(n, SENSOR_PIXELS + 2 * pad, k)[:, :, k // 2]
                stripe_type = np.take(self._stripe_type, centres)
                stripe_bit = np.take(self._stripe_bit, centres)
                if self.marking_offset_m is not None:  # a stripe is painted on the white track only
                    painted = np.take(self.plain_codes, ri.reshape(n, SENSOR_PIXELS + 2 * pad, k)[:, :, k // 2]) == 1
                    stripe_type = np.where(painted, stripe_type, np.uint8(0))
                    stripe_bit = np.where(painted, stripe_bit, np.uint8(0))
                self._last_stripe_type = stripe_type[:, pad:-pad]
                self._last_stripe_bit = stripe_bit[:, pad:-pad]
            sums = self._pixel_sums(codes)
            # the true state reads the car's own track: a neighbour's white at the border is no turn
            self._last_sums = sums if codes is own else self._pixel_sums(own)
            self._last_seen_sums = sums
            white = (sums & np.uint8(15)).astype(np.float32)
            black = (sums >> np.uint8(4)).astype(np.float32)
            floor = self.floor_refl[:, None]
            if np.any(self.patch_on):
                # the floor under the patch (a soft-edged span of the line) has the patch's reflectance
                padded = np.arange(1 - pad, SENSOR_PIXELS + 1 + pad, dtype=np.float32)[None, :]
                edge = (np.abs(padded - self.patch_centre[:, None]) - self.patch_half_px[:, None]) / np.float32(1.5)
                weight = np.where(self.patch_on[:, None], 1.0 / (1.0 + np.exp(np.clip(edge, -30, 30))), 0.0)
                floor = (floor + weight * (self.patch_refl[:, None] - floor)).astype(np.float32)
            scene = white * ((1.0 - floor) / k)
            scene += black * ((self.tape_refl[:, None] - floor) / k)
            scene += floor
            if self.finish_refl is not None:
                # a pixel whose centre lies on a FinishLine stripe sees that stripe's material instead of tape
                on = stripe_type == _FINISH_CODE
                refl = np.where(stripe_bit == 2, self.finish_refl[:, 1:2], self.finish_refl[:, 0:1])
                scene += np.where(on, black * ((refl - self.tape_refl[:, None]) / k), np.float32(0.0))
        irr = blur(scene, self._psf)
        irr *= self._static_gain
        shaded = np.flatnonzero(self.shadow_on & (not uniform_white))
        if shaded.size:
            z = (self._pixel_index[None, :] - self.shadow_centre[shaded, None]) / self.shadow_sigma[shaded, None]
            irr[shaded] *= 1.0 - self.shadow_depth[shaded, None] * np.exp(-0.5 * z * z)
        lit = np.flatnonzero(self.spot_on & (not uniform_white))
        if lit.size:
            z = (self._pixel_index[None, :] - self.spot_centre[lit, None]) / self.spot_sigma[lit, None]
            irr[lit] *= 1.0 + self.spot_gain[lit, None] * np.exp(-0.5 * z * z)
        return irr

    def _pixel_sums(self, codes: np.ndarray) -> np.ndarray:
        """Per rendered pixel, the sum of its subsamples' codes: white count in the low nibble, black count in the
        high one."""
        k = self.config.camera.subsamples
        if k == 4:
            # the 4 subsample codes of a pixel are 4 consecutive bytes: their sum
            # is the top byte of (word * 0x01010101) (no byte sum exceeds 4 * 16 + 4)
            words = codes.view(np.uint32)
            return ((words * np.uint32(0x01010101)) >> np.uint32(24)).astype(np.uint8)
        return codes.reshape(self.num_cars, SENSOR_PIXELS + 2 * self._pad, k).sum(axis=2, dtype=np.uint8)

    @property
    def plain_codes(self) -> np.ndarray:
        """Subsample code of each floor-map cell for the track without its markings (stripes back to white)."""
        if not hasattr(self, "_plain_codes"):  # once per world
            plain = np.where(self.circuit.stripe_map.ravel() > 0, WHITE, self.circuit.floor_map.ravel())
            codes = np.zeros(3, dtype=np.uint8)
            codes[WHITE], codes[BLACK] = 1, 16
            self._plain_codes = codes[plain]
        return self._plain_codes

    def _shifted_cells(self, col: np.ndarray, row: np.ndarray, left_m: np.ndarray) -> np.ndarray:
        """Flat floor-map cells ``left_m`` (per car) to the right of the sample points across each car's heading:
        where a copy of the floor laid ``left_m`` to the left shows what those cells hold."""
        c, s = np.cos(self.heading), np.sin(self.heading)
        shift = left_m / self._res
        cs = (col + (s * shift).astype(np.float32)[:, None]).astype(np.int32)
        rs = (row - (c * shift).astype(np.float32)[:, None]).astype(np.int32)
        np.clip(cs, 0, self._cols - 1, out=cs)
        np.clip(rs, 0, self._rows - 1, out=rs)
        rs *= np.int32(self._cols)
        rs += cs
        return rs

    def _with_neighbour(self, col: np.ndarray, row: np.ndarray, codes: np.ndarray) -> np.ndarray:
        """The sample codes with each car's neighbouring track drawn on the floor beside its own.

        The neighbour is the circuit's own track (without markings) laid ``neighbour_shift_m`` across the car's
        heading: parallel to the track while the car runs along a straight. It covers floor only; the car's own
        track stays on top.
        """
        other = np.take(self.plain_codes, self._shifted_cells(col, row, self.neighbour_shift_m))
        on = (self.neighbour_shift_m != 0)[:, None]
        return np.where(on & (codes == 0), other, codes)

    def _offset_markings(self, col: np.ndarray, row: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Floor codes of the sample ``cells`` with each car's markings laid ``marking_offset_m`` beside the
        centreline, and the cells where their stripes are looked up.

        The scan line runs across the track, so a marking laid ``o`` to the left shows the stripe found ``o``
        to the right along the line. A stripe is painted on the track: over the white and the edge lines
        (where it merges with the line), not on the floor beyond.
        """
        rs = self._shifted_cells(col, row, self.marking_offset_m)
        plain = np.take(self.plain_codes, cells)
        striped = (np.take(self._stripe_type, rs) > 0) & (plain == 1)
        return np.where(striped, np.uint8(16), plain), rs

    def _truth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True state, piece state and centreline pixel of each car's scan line (after a render).

        The piece state is the state of the piece under the centre of the scan
        line, followed along the chain. On plain track (straights and arcs)
        and on crossings the true state is what the scan line crosses, read
        from the map without noise or optics, as the published classes are
        defined (spec section 2): white reaching both borders is Crossing (on
        a crossing piece), white reaching the left border and not the right
        is LeftTurn (most of pixels 1-3 on white, no edge line in pixels
        1-2), the mirror RightTurn, neither Straight. A crossing seen
        at a slant therefore starts and ends with a few turn-like frames.
        A marking is the true state when the scan line crosses at least half
        of its stripes (3 of StartSpeedLimit's 5, 2 of EndSpeedLimit's 3, 1 of
        FinishLine's 2), whichever piece its centre is on.
        """
        px, py = self._scan_centre()
        piece, s, d = self.circuit.advance(self.piece, px, py, steps=4)
        # d: the scan-line centre lies d metres left of the centreline, so the
        # centreline is d metres to its right: a larger pixel index
        centre = self.config.camera.centre_px + d / self.pixel_m
        piece_state = self.circuit.arrays["state"][piece]
        k = self.config.camera.subsamples
        white = self._last_sums & np.uint8(15)
        black = self._last_sums >> np.uint8(4)
        # output pixels 1..3 and 140..142 (the padded render starts at pixel 1 - pad);
        # an edge line touching pixel 1 or 2 means the white does not reach the border
        p = self._pad
        left_white = (white[:, p:p + 3].sum(axis=1) > 3 * k // 2) & (black[:, p:p + 2].sum(axis=1) == 0)
        right_white = (white[:, -3 - p:-p].sum(axis=1) > 3 * k // 2) & (black[:, -2 - p:-p].sum(axis=1) == 0)
        visual = np.where(left_white & ~right_white, _LEFT, np.where(right_white & ~left_white, _RIGHT,
                          np.where(left_white & right_white, piece_state, _STRAIGHT)))
        truth = np.where(np.isin(piece_state, (_STRAIGHT, _LEFT, _RIGHT, _CROSSING)), visual, piece_state)
        truth = np.where(np.isin(piece_state, _MARKING_STATES), visual, truth)
        # a marking is in view when the scan line crosses at least half of its stripes
        best = np.zeros(self.num_cars)
        for code, (state, count) in _MARKINGS.items():
            bits = np.bitwise_or.reduce(np.where(self._last_stripe_type == code, self._last_stripe_bit, 0), axis=1)
            seen = _POPCOUNT[bits] / count
            take = (seen >= 0.5) & (seen > best)
            truth = np.where(take, state, truth)
            best = np.where(take, seen, best)
        return truth, piece_state, centre

    def observe(self) -> Frame:
        """Render both cameras at the current poses (advances the noise generator)."""
        irr = self.render_irradiance()
        t = self.time_s
        cam = self.config.camera
        student_light = self.light * flicker_gain(self.flicker_depth, self.flicker_phase, t, self.student_exposure_ms)
        expert_light = self.light * flicker_gain(self.flicker_depth, self.flicker_phase, t, self.expert_exposure_ms)
        student = expose(irr, self.student_exposure_ms, student_light, self.student_sensor, cam, self.rng)
        expert = expose(irr, self.expert_exposure_ms, expert_light, self.expert_sensor, cam, self.rng)
        truth, piece_state, centre = self._truth()
        self._last_centre = centre
        _, _, d_car = self.circuit.advance(self.piece, self.x, self.y, steps=0)
        return Frame(student=student, expert=expert, truth=truth, piece_state=piece_state, true_centre_px=centre,
                     student_exposure_ms=self.student_exposure_ms.copy(),
                     expert_exposure_ms=self.expert_exposure_ms.copy(), light_dn_per_ms=self.light.copy(),
                     time_s=t, x_m=self.x.copy(), y_m=self.y.copy(), heading_rad=self.heading.copy(),
                     speed_m_s=self.speed.copy(), piece=self.piece.copy(), lap=self.lap.copy(),
                     off_track=np.abs(d_car) > self.circuit.track_width_m / 2)

    def calibration_lines(self, frames: int = 200, camera: str = "expert") -> np.ndarray:
        """Lines of one camera looking at a uniform white target, ``(frames, N, 143)`` uint8.

        This is how the expert's flat field is taken (spec section 6: p90 of
        ~200 frames on a uniform white surface). Uses the camera's current exposure.
        """
        if camera not in ("expert", "student"):
            raise SimError(f"camera = {camera!r}: expected 'expert' or 'student'")
        sensor = self.expert_sensor if camera == "expert" else self.student_sensor
        exposure = self.expert_exposure_ms if camera == "expert" else self.student_exposure_ms
        irr = self.render_irradiance(uniform_white=True)
        return np.stack([expose(irr, exposure, self.light, sensor, self.config.camera, self.rng)
                         for _ in range(frames)])

    # ------------------------------------------------------------------ dynamics

    def step(self, line_centre_px: np.ndarray | None = None, states: np.ndarray | None = None,
             expert_exposure_ms: np.ndarray | float | None = None) -> Frame:
        """Drive every car one frame period and return the next frame.

        Args:
            line_centre_px: where the driver sees the track centre on the scan
                line (output pixel index), per car; NaN steers straight on.
                None follows the true centreline (an oracle driver).
            states: the states the driver recognised in the last frame; a
                StartSpeedLimit / EndSpeedLimit opens / closes the speed-limit
                zone. None uses the map's zones.
            expert_exposure_ms: Cam-CVA's exposure for the next frame (the
                expert's auto-exposure); None keeps the current one.
        """
        n, vc, cam = self.num_cars, self.config.vehicle, self.config.camera
        dt = vc.dt_s
        if line_centre_px is None:
            centre = self._last_centre
        else:
            centre = np.asarray(line_centre_px, dtype=np.float64)
            if centre.shape != (n,):
                raise SimError(f"line_centre_px has shape {centre.shape}: expected ({n},), one per car")
        if states is None:
            self.limited = self.circuit.arrays["speed_limited"][self.piece]
        else:
            states = np.asarray(states)
            if states.shape != (n,):
                raise SimError(f"states has shape {states.shape}: expected ({n},), one per car")
            self.limited = np.where(states == _START, True, np.where(states == _END, False, self.limited))
        if expert_exposure_ms is not None:
            exp = np.broadcast_to(np.asarray(expert_exposure_ms, dtype=np.float32), (n,))
            if not np.all((exp >= 0.01) & (exp <= 94.4)):
                raise SimError("expert_exposure_ms outside the MLX75306's 0.01-94.4 ms integration range")
            self.expert_exposure_ms = exp.copy()
        # sway: Ornstein-Uhlenbeck aim offset
        rng = self.rng
        decay = math.exp(-dt / vc.sway_tau_s)
        self.sway = self.sway * decay + vc.sway_px * math.sqrt(1 - decay ** 2) * rng.standard_normal(n)
        known = np.isfinite(centre)
        aim_px = np.where(known, centre, cam.centre_px) + self.sway
        target = steer_towards(-(aim_px - cam.centre_px) * cam.pixel_m, cam.lookahead_m, vc)
        # a driver that does not see the track goes straight on (through a crossing)
        target = np.where(known, target, 0.0)
        self.steer += (target - self.steer) * min(1.0, dt / vc.steer_tau_s)
        v_target = np.where(self.limited, vc.limited_speed_m_s, vc.speed_m_s)
        self.speed += (v_target - self.speed) * min(1.0, dt / vc.speed_tau_s)
        self.x, self.y, self.heading = integrate(self.x, self.y, self.heading, self.speed, self.steer, dt,
                                                 vc.wheelbase_m)
        before = self.piece
        self.piece, _, _ = self.circuit.advance(self.piece, self.x, self.y, steps=2)
        self.lap += (self.piece < before) & (before - self.piece > len(self.circuit.pieces) // 2)
        self.time_s += dt
        self._drift_scene()
        return self.observe()

    def _drift_scene(self) -> None:
        """Slow changes within a session: light steps, floor reflectance, shadow motion."""
        rng, n, sc = self.rng, self.num_cars, self.config.scene
        steps = rng.uniform(size=n) < sc.light_step_per_frame
        if np.any(steps):
            factor = rng.uniform(sc.light_step_factor[0], sc.light_step_factor[1], n).astype(np.float32)
            lo, hi = sc.light_dn_per_ms
            self.light = np.where(steps, np.clip(self.light * factor, 0.5 * lo, 2.0 * hi), self.light)
        lo, hi = sc.floor_reflectance
        self.floor_refl = np.clip(self.floor_refl + sc.floor_drift_per_frame *
                                  rng.standard_normal(n, dtype=np.float32), lo, hi)
        self.shadow_velocity = np.clip(self.shadow_velocity + 0.05 * rng.standard_normal(n, dtype=np.float32),
                                       -0.5, 0.5)
        self.shadow_centre = np.mod(self.shadow_centre + self.shadow_velocity, SENSOR_PIXELS + 40) - 20
        if sc.floor_patch_probability > 0:
            self.patch_velocity = np.clip(self.patch_velocity + 0.05 * rng.standard_normal(n, dtype=np.float32),
                                          -0.5, 0.5)
            self.patch_centre = np.mod(self.patch_centre + self.patch_velocity, SENSOR_PIXELS + 80) - 40
        if sc.spot_probability > 0:
            self.spot_velocity = np.clip(self.spot_velocity + 0.05 * rng.standard_normal(n, dtype=np.float32),
                                         -0.5, 0.5)
            self.spot_centre = np.mod(self.spot_centre + self.spot_velocity, SENSOR_PIXELS + 40) - 20
