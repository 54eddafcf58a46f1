"""Energy of the timed solver chunks, where the hardware reports it.

GPU: the board's cumulative energy counter through NVML (`nvidia-ml-py`, imported as
`pynvml`; nvmlDeviceGetTotalEnergyConsumption, millijoules, Volta and later), read at
the start and end of every timed chunk, so output and idle time between chunks do not
count. Where the counter is missing, the board power (nvmlDeviceGetPowerUsage) at both
ends of a chunk times its duration. CPU: the package energy counters of Linux powercap
(RAPL, /sys/class/powercap/intel-rapl:N/energy_uj, wrap-around corrected). Where
neither is exposed the meter says why, and the record keeps that reason.

Counters tick at the hardware's own rate (NVML's energy counter about every 10-100 ms),
so joules of a run of a few milliseconds are unreliable; `summary` reports the number
of chunks and the measured seconds beside the joules so a reader can judge.
"""

from __future__ import annotations

import glob
import os
import time
from typing import Optional

POWERCAP = "/sys/class/powercap"


class Meter:
    """Accumulates energy over explicitly bracketed intervals (begin/end)."""

    source = "none"

    def __init__(self, reason: str = ""):
        self.reason = reason
        self.joules = 0.0
        self.seconds = 0.0
        self.chunks = 0
        self._e0: Optional[float] = None
        self._t0 = 0.0

    @property
    def available(self) -> bool:
        return not self.reason

    def _read(self) -> Optional[float]:
        """Cumulative energy in joules, or None."""
        return None

    def begin(self) -> None:
        if self.available:
            self._e0 = self._read()
            self._t0 = time.perf_counter()

    def end(self) -> None:
        if not self.available or self._e0 is None:
            return
        e1 = self._read()
        dt = time.perf_counter() - self._t0
        if e1 is not None:
            self.joules += self._delta(self._e0, e1, dt)
            self.seconds += dt
            self.chunks += 1
        self._e0 = None

    def _delta(self, e0: float, e1: float, dt: float) -> float:
        return e1 - e0

    def close(self) -> None:
        pass

    def summary(self, particle_steps: int) -> dict:
        if not self.available:
            return {"available": False, "source": self.source, "reason": self.reason}
        out = {"available": True, "source": self.source, "joules": self.joules,
               "seconds": self.seconds, "chunks": self.chunks}
        if self.seconds > 0:
            out["watts_mean"] = self.joules / self.seconds
        if particle_steps > 0 and self.chunks:
            out["nj_per_particle_step"] = self.joules / particle_steps * 1e9
        return out


class NvmlMeter(Meter):
    source = "nvml"

    def __init__(self, index: int = 0):
        super().__init__()
        try:
            import pynvml  # nvidia-ml-py
        except ImportError:
            self.reason = "nvidia-ml-py (pynvml) is not installed"
            return
        self._nv = pynvml
        try:
            pynvml.nvmlInit()
            self._h = pynvml.nvmlDeviceGetHandleByIndex(index)
        except Exception as exc:  # no driver, no device
            self.reason = f"NVML unavailable: {exc}"
            return
        try:
            pynvml.nvmlDeviceGetTotalEnergyConsumption(self._h)
            self._counter = True
            self.source = "nvml-energy-counter"
        except Exception:
            try:
                pynvml.nvmlDeviceGetPowerUsage(self._h)
            except Exception as exc:
                self.reason = f"NVML reports neither energy nor power: {exc}"
                return
            self._counter = False
            self.source = "nvml-power"

    def _read(self) -> Optional[float]:
        try:
            if self._counter:
                return self._nv.nvmlDeviceGetTotalEnergyConsumption(self._h) / 1000.0
            return self._nv.nvmlDeviceGetPowerUsage(self._h) / 1000.0     # watts
        except Exception:
            return None

    def _delta(self, e0: float, e1: float, dt: float) -> float:
        if self._counter:
            return e1 - e0
        return 0.5 * (e0 + e1) * dt          # power at both ends x duration

    def close(self) -> None:
        if self.available:
            try:
                self._nv.nvmlShutdown()
            except Exception:
                pass


class RaplMeter(Meter):
    source = "rapl"

    def __init__(self, root: str = POWERCAP):
        super().__init__()
        zones = sorted(z for z in glob.glob(os.path.join(root, "intel-rapl:*"))
                       if os.path.basename(z).count(":") == 1)      # packages, not sub-zones
        self._zones = []
        for z in zones:
            try:
                rng = int(open(os.path.join(z, "max_energy_range_uj")).read())
                int(open(os.path.join(z, "energy_uj")).read())
                self._zones.append((z, rng))
            except (OSError, ValueError):
                continue
        if not self._zones:
            self.reason = (f"no readable RAPL package counter under {root} "
                           "(a VM or a kernel without powercap exposes none)")

    def _read_all(self) -> list[int]:
        return [int(open(os.path.join(z, "energy_uj")).read()) for z, _ in self._zones]

    def begin(self) -> None:
        if self.available:
            try:
                self._raw0 = self._read_all()
            except (OSError, ValueError):
                self._raw0 = None
            self._t0 = time.perf_counter()
            self._e0 = 0.0

    def end(self) -> None:
        if not self.available or getattr(self, "_raw0", None) is None:
            return
        try:
            raw1 = self._read_all()
        except (OSError, ValueError):
            return
        dt = time.perf_counter() - self._t0
        j = 0.0
        for (a, b, (_, rng)) in zip(self._raw0, raw1, self._zones):
            j += ((b - a) % (rng + 1)) / 1e6       # the counter wraps at max_energy_range_uj
        self.joules += j
        self.seconds += dt
        self.chunks += 1
        self._raw0 = None


def meter_for(device: str) -> Meter:
    """The meter of a run on `device` ("gpu" or "cpu"); set EMPS_ENERGY=0 to switch it off."""
    if os.environ.get("EMPS_ENERGY", "1") == "0":
        m = Meter("switched off (EMPS_ENERGY=0)")
        return m
    return NvmlMeter() if device == "gpu" else RaplMeter()
