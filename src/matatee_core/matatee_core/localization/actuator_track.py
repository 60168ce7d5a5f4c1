"""The actuator pose at each array sample's instant (localization_node and the offline
evaluator share it, so a bag re-localizes as the live node did)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from matatee_core.rotation import matrix_to_rotvec, rotvec_to_matrix

WAIT = 0.02  # s, how long an array sample waits for the pose of its instant (localization_node)


class ActuatorTrack:
    """The actuator pose at an array sample's instant, as localization_node computes it:
    linear in position and along the geodesic in rotation between the two poses around t,
    extrapolated at most one pose interval (and 10 ms) past the newest; an older-than-timeout
    newest pose is passed with its own stamp (so the pipeline marks the state DEGRADED).
    Why interpolate: at 0.25 m/s a pose 8 ms old puts the actuator 2 mm off,
    tens of uT at the sensors."""

    def __init__(self, timeout: float, keep: int = 50) -> None:
        self.timeout = float(timeout)
        self.keep = int(keep)
        self.poses = []  # (t, p (3,), R (3, 3)), stamps increasing

    def clear(self) -> None:
        """Forget every pose (time went backwards, or a reset): the next pose starts anew."""
        self.poses = []

    @property
    def newest_stamp(self) -> float | None:
        """s, the newest pose's stamp (None: no pose)."""
        return self.poses[-1][0] if self.poses else None

    def add(self, t: float, p: npt.ArrayLike, R: npt.ArrayLike) -> None:
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            raise ValueError(f'actuator pose at {t} is not finite')
        if self.poses and t <= self.poses[-1][0]:
            raise ValueError(f'actuator pose stamp {t:.6f} s not after the previous one')
        self.poses.append((float(t), np.asarray(p, float), np.asarray(R, float)))
        if len(self.poses) > self.keep:
            del self.poses[: -self.keep]

    def awaits(self, t: float) -> bool:
        """Whether an array sample at t should wait for a newer pose: the stream is alive (its
        newest pose within the timeout) and no pose at or after t has arrived yet."""
        if not self.poses:
            return False
        newest = self.poses[-1][0]
        return newest < t and t - newest <= self.timeout

    def at(self, t: float) -> tuple[float, npt.NDArray[np.float64], npt.NDArray[np.float64]] | None:
        poses = self.poses
        if not poses:
            return None
        if t - poses[-1][0] > self.timeout:
            return poses[-1]
        for (t0, p0, R0), (t1, p1, R1) in zip(reversed(poses[:-1]), reversed(poses)):
            if t0 <= t <= t1 or t > t1:
                a = (t - t0) / (t1 - t0)
                a = min(a, 1.0 + min(t1 - t0, 0.01) / (t1 - t0))
                return t, p0 + a * (p1 - p0), R0 @ rotvec_to_matrix(a * matrix_to_rotvec(R0.T @ R1))
        return poses[0]


def array_turns(
    t_arr: npt.ArrayLike, t_act: npt.ArrayLike, wait: float, timeout: float
) -> npt.NDArray[np.float64]:
    """When each array sample is localized (s, on the stamps' clock), the rule of
    ActuatorTrack.awaits over a whole recording: at its stamp, or, when no actuator pose at its
    stamp exists but the stream is alive (the newest earlier pose within `timeout`), at the
    first later pose or `wait` after its stamp, whichever is first."""
    t_arr = np.asarray(t_arr, float)
    t_act = np.sort(np.asarray(t_act, float))
    if wait <= 0.0 or len(t_act) == 0:
        return t_arr.copy()
    j = np.searchsorted(t_act, t_arr, side='left')  # first pose at or after t
    nxt = np.where(j < len(t_act), t_act[np.minimum(j, len(t_act) - 1)], np.inf)
    prev = np.where(j > 0, t_act[np.maximum(j - 1, 0)], -np.inf)
    waits = (nxt > t_arr) & (t_arr - prev <= timeout)
    return np.where(waits, np.minimum(nxt, t_arr + wait), t_arr)
