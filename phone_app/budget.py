"""ARM9 cycle cost model and the per-frame CPU scheduler of the Nokia 5500 (ARM926EJ-S, 235 MHz).

Why a model rather than host timing: the host is ~100x faster and its speed varies; the paper's constraint is the
phone. Every hot kernel counts the operations it actually performs (pixels touched, particles times observations,
cells traversed) and this module turns those counts into ARM9 cycles with per-operation costs:

ARM926EJ-S facts used: 1 cycle ALU/branch-not-taken, 3 cycles taken branch, 1-cycle load hit (+1 use stall),
MUL 2-3 cycles, no hardware divider (a 32-bit software division ~40 cycles), no FPU, 16 KB D-cache with 32-byte
lines and ~30-cycle SDRAM line fills. A 176x144x3 frame (76 KB) never fits the cache, so every full-frame pass
pays a line fill per 32 bytes (~1 cycle/byte, 3 cycles per BGR pixel, 1 per byte-mask pixel).

Per-kernel costs (cycles) — each line names the work:
- capture: camera-server YUV420 -> BGR888 conversion, ~20 cycles/pixel (table lookups, clamps, stores) + cache.
- classify: per pixel 3 loads, 15-bit colour-cube index, one class-table load, store: ~9 cycles + 3 cache.
- morphology: 3x3 opening of each class mask, bit-packed 32 pixels/word: ~2 cycles/pixel/class.
- labelling: two-pass connected components with union-find on a byte mask: ~14 cycles/pixel/class + 1 cache.
- column scan: bottom-up per column and class, ~4 cycles per row visited.
- polar: per detection two table loads, one MUL, shifts, certainty with one software division: ~110 cycles.
- faces: per contact column one table load and MUL for the lateral offset, five multiply-accumulates for the
  second moments and the run/corner tests: ~30; per fitted face two integer square roots, an atan2 and three
  software divisions: ~400.
- filter predict: per particle 2 Irwin-Hall normals (4 RNG steps of ~8 cycles each), 2 table trig, 4 MUL: ~90.
- filter update: per particle and observation: table trig and 2 MUL for the end point, 2 software divisions for
  the cell index (~80), one map load, weight accumulate: ~110; per particle weight decay and renormalisation ~60.
- resample: per particle one RNG draw plus a binary search over the cumulative weights (7 steps x 6): ~60.
- map observe: per detection ~130 (end point + cell + saturating update); per cell traversed by a view ray ~25;
  per landmark-circle test ~45 (dot products, one software division for the projection).
A fixed OS share (Symbian, camera viewfinder, Bluetooth stack) is reserved: `os_share_permille`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

PHONE_MHZ = 235
US_PER_S = 1_000_000


@dataclass(frozen=True)
class CostModel:
    """Cycles per counted operation (see module docstring for where each number comes from)."""

    capture_per_px: int = 23
    classify_per_px: int = 12
    morph_per_px_class: int = 2
    label_per_px_class: int = 15
    scan_per_row: int = 4
    polar_per_detection: int = 110
    frame_overhead: int = 20_000
    face_per_point: int = 30
    face_per_fit: int = 400
    predict_per_particle: int = 90
    update_per_particle_obs: int = 110
    update_per_particle: int = 60
    free_ray_per_particle_cell: int = 25
    resample_per_particle: int = 60
    map_per_detection: int = 130
    map_per_ray_cell: int = 25
    map_per_circle_test: int = 45

    def vision(self, pixels: int, mask_classes: int, label_classes: int, rows_scanned: int, detections: int) -> int:
        return (self.frame_overhead + pixels * (self.capture_per_px + self.classify_per_px)
                + pixels * mask_classes * self.morph_per_px_class + pixels * label_classes * self.label_per_px_class
                + rows_scanned * self.scan_per_row + detections * self.polar_per_detection)

    def faces(self, points: int, fits: int) -> int:
        return points * self.face_per_point + fits * self.face_per_fit

    def predict(self, particles: int, steps: int) -> int:
        return particles * steps * self.predict_per_particle

    def update(self, particles: int, observations: int, ray_cells: int) -> int:
        return particles * (self.update_per_particle + observations * self.update_per_particle_obs
                            + ray_cells * self.free_ray_per_particle_cell)

    def resample(self, particles: int) -> int:
        return particles * self.resample_per_particle

    def map_observe(self, detections: int, ray_cells: int, circle_tests: int) -> int:
        return (detections * self.map_per_detection + ray_cells * self.map_per_ray_cell
                + circle_tests * self.map_per_circle_test)


DEFAULT_COST = CostModel()


@dataclass
class KernelCycles:
    """Accumulated modelled cycles and calls per kernel (goes into metrics.json)."""

    cycles: dict[str, int] = field(default_factory=dict)
    calls: dict[str, int] = field(default_factory=dict)

    def add(self, kernel: str, cycles: int) -> None:
        self.cycles[kernel] = self.cycles.get(kernel, 0) + int(cycles)
        self.calls[kernel] = self.calls.get(kernel, 0) + 1

    def as_dict(self) -> dict[str, dict[str, int]]:
        return {k: {"cycles": self.cycles[k], "calls": self.calls[k]} for k in sorted(self.cycles)}


@dataclass
class CpuCounters:
    """What the scheduler did; named after the failures it avoids."""

    frames_offered: int = 0
    frames_processed: int = 0
    frames_dropped_busy: int = 0
    vision_skipped_degraded: int = 0
    busy_us: int = 0


class PhoneCpu:
    """One-core scheduler: a frame's work occupies the CPU for cycles / available clock; frames arriving meanwhile
    are dropped (the camera keeps only the newest viewfinder frame, as on the phone).

    Use: `if cpu.accept_frame(now_us): ...run kernels, collect cycles...; ready = cpu.finish(now_us, cycles)`;
    apply the frame's results at `ready` (virtual time).
    """

    def __init__(self, mhz: int = PHONE_MHZ, os_share_permille: int = 250) -> None:
        if int(mhz) <= 0:
            raise ValueError(f"PhoneCpu: clock must be > 0 MHz, got {mhz}")
        if not 0 <= int(os_share_permille) < 1000:
            raise ValueError(f"PhoneCpu: os_share_permille must be in 0..999, got {os_share_permille}")
        self.mhz = int(mhz)
        self.os_share_permille = int(os_share_permille)
        self.busy_until_us = 0
        self.counters = CpuCounters()
        self.kernels = KernelCycles()

    @property
    def app_cycles_per_s(self) -> int:
        """Cycles per second left for the app after the OS share."""
        return self.mhz * US_PER_S * (1000 - self.os_share_permille) // 1000

    def busy(self, now_us: int) -> bool:
        return now_us < self.busy_until_us

    def accept_frame(self, now_us: int) -> bool:
        """Offer a frame; False (and counted as dropped) when the previous frame's work is still running."""
        self.counters.frames_offered += 1
        if self.busy(now_us):
            self.counters.frames_dropped_busy += 1
            return False
        return True

    def duration_us(self, cycles: int) -> int:
        """Virtual time the work takes (rounded up)."""
        cps = self.app_cycles_per_s
        return (int(cycles) * US_PER_S + cps - 1) // cps

    def finish(self, start_us: int, cycles_by_kernel: dict[str, int]) -> int:
        """Charge a frame's kernels; returns the virtual time at which its results are ready."""
        total = 0
        for name, cyc in cycles_by_kernel.items():
            self.kernels.add(name, cyc)
            total += int(cyc)
        dur = self.duration_us(total)
        self.busy_until_us = max(self.busy_until_us, start_us) + dur
        self.counters.frames_processed += 1
        self.counters.busy_us += dur
        return self.busy_until_us

    def metrics(self) -> dict:
        c = self.counters
        return {"phone_mhz": self.mhz, "os_share_permille": self.os_share_permille,
                "frames_offered": c.frames_offered, "frames_processed": c.frames_processed,
                "frames_dropped_busy": c.frames_dropped_busy, "vision_skipped_degraded": c.vision_skipped_degraded,
                "busy_us": c.busy_us, "kernels": self.kernels.as_dict()}


class Budget:
    """What the phone app uses per frame: the modelled cycles of one frame's kernels and their duration.

    `frame_cycles` is called when a frame is accepted, before the filter and map run (their result is applied
    after the delay), so it charges them from the work the frame implies: particles x observations, rays x
    landmarks. mhz may be fractional (`--phone-mhz 60.5`); it is held as integer kHz.
    """

    def __init__(self, mhz: float = PHONE_MHZ, os_share_permille: int = 250, cost: CostModel = DEFAULT_COST) -> None:
        khz = int(round(float(mhz) * 1000))
        if khz <= 0:
            raise ValueError(f"Budget: phone clock must be > 0 MHz, got {mhz}")
        if not 0 <= int(os_share_permille) < 1000:
            raise ValueError(f"Budget: os_share_permille must be in 0..999, got {os_share_permille}")
        self.khz = khz
        self.os_share_permille = int(os_share_permille)
        self.cost = cost
        self.kernels = KernelCycles()

    def frame_cycles(self, result, pf, recency_map) -> int:
        """Cycles of vision + filter update (+ resample) + map observe for this frame; recorded per kernel."""
        c = self.cost
        n = int(pf.n)
        landmarks = sum(1 for d in result.detections if d.cls in ("wall", "gate"))
        border = len(getattr(result, "border_rays", ()))
        free = len(result.free_rays)
        cell = max(1, int(recency_map.cell_mm))
        ray_cells = sum(int(length) for _, length in result.free_rays) // cell
        mapped = int((recency_map.grid > 0).sum())
        parts = {
            "vision": int(result.cycles),
            "filter_update": c.update(n, landmarks + border + free, ray_cells * 2),
            "filter_resample": c.resample(n) if landmarks + border else 0,
            "map_observe": c.map_observe(landmarks, ray_cells * 4 + landmarks * 4, free * mapped),
        }
        for k, v in parts.items():
            self.kernels.add(k, v)
        return sum(parts.values())

    def charge(self, kernel: str, cycles: int) -> None:
        """Record work outside frames (e.g. the filter's predict after MOTION_DONE)."""
        self.kernels.add(kernel, cycles)

    def us_for(self, cycles: int) -> int:
        """Virtual microseconds the work takes on the app's share of the clock (rounded up)."""
        cycles_per_s = self.khz * 1000 * (1000 - self.os_share_permille) // 1000
        return (int(cycles) * US_PER_S + cycles_per_s - 1) // cycles_per_s

    def totals(self) -> dict[str, int]:
        return {k: self.kernels.cycles[k] for k in sorted(self.kernels.cycles)}


class Degrader:
    """Keeps the per-frame work inside the frame interval: fewer particles first, then skipped vision.

    Why this order: the filter's update cost is linear in particles and 50 particles still work (paper, [5]);
    skipping vision loses both localisation and mapping for that frame, so it is the last resort.
    Decisions use the last frame's cost, in integer microseconds.
    """

    def __init__(self, nominal_particles: int, min_particles: int = 25, high_permille: int = 900,
                 low_permille: int = 500) -> None:
        if not 1 <= min_particles <= nominal_particles:
            raise ValueError(f"Degrader: need 1 <= min_particles <= nominal ({min_particles}, {nominal_particles})")
        self.nominal = nominal_particles
        self.minimum = min_particles
        self.high = high_permille
        self.low = low_permille
        self.particles = nominal_particles
        self.skip_vision_every = 0  # 0 = never; k = skip vision on every k-th frame
        self._frame = 0

    def after_frame(self, frame_cost_us: int, frame_interval_us: int) -> None:
        """Adapt to the cost of the frame just processed."""
        load = frame_cost_us * 1000 // max(1, frame_interval_us)
        if load > self.high:
            if self.particles > self.minimum:
                self.particles = max(self.minimum, self.particles * 3 // 4)
            else:
                self.skip_vision_every = 2 if self.skip_vision_every == 0 else max(2, self.skip_vision_every)
        elif load < self.low:
            if self.skip_vision_every:
                self.skip_vision_every = 0
            elif self.particles < self.nominal:
                self.particles = min(self.nominal, self.particles * 5 // 4 + 1)

    def run_vision_now(self) -> bool:
        """Call once per accepted frame."""
        self._frame += 1
        return not (self.skip_vision_every and self._frame % self.skip_vision_every == 0)
