"""The observation history's rows kept in a ring as the world steps: the fast builder's history.

The history reads, for the ego and the nearest vehicles now, their (x, y, heading, speed) in each of the
last `history_steps` snapshots of `world.history`. Looking every vehicle up in every past snapshot was
~80 dictionary reads and list appends a step (the largest part of the observations on a junction).
Here each snapshot is written once, when it arrives, into a ring: a slot per vehicle (slot 0 the ego),
a column per position in the history modulo the window, each cell stamped with the position it holds,
so a stale cell can never be read as a current one. The history is then one compiled gather.

The ring follows the history it is handed: when that history is the one it saw plus one state
(an episode stepping), it writes that state; anything else (a reset, another world, recorded frames
out of order) rebuilds it from the window's states. It never changes what the history contains.
"""

from __future__ import annotations

import numpy as np

from stage_sumo.observations.kernels import write_track_rows

INITIAL_SLOTS = 64
"""Vehicle slots to start with; the ring doubles when every slot holds a vehicle seen within the window."""


class HistoryTracks:
    """`update(history)` -> the newest state's position; `slots(ids)` -> their slots (-1 unknown); `ring`,
    `stamps`: what `kernels.history_from_tracks` reads."""

    def __init__(self, steps: int):
        self.steps = int(steps)
        self._allocate(INITIAL_SLOTS)
        self._last = None  # the newest state written (held, so its identity cannot be reused)
        self._length = 0   # len(history) when it was written

    def _allocate(self, capacity: int) -> None:
        self.ring = np.zeros((capacity, self.steps, 4), dtype=np.float64)
        self.stamps = np.full((capacity, self.steps), -1, dtype=np.int64)
        self._last_seen = np.full(capacity, -1, dtype=np.int64)
        self._slot_of: dict[str, int] = {}
        self._free = list(range(capacity - 1, 0, -1))  # slot 0 is the ego's

    def update(self, history) -> int:
        """Bring the ring up to `history` (a sequence of WorldStates, oldest first); the position of its last."""
        length = len(history)
        if length == 0:
            self._allocate(len(self._last_seen))
            self._last, self._length = None, 0
            return -1
        newest = history[-1]
        if newest is self._last and length == self._length:
            return length - 1
        if length >= 2 and length == self._length + 1 and history[-2] is self._last:
            self._write(newest, length - 1)
        else:
            self._allocate(len(self._last_seen))
            for position in range(max(length - self.steps, 0), length):
                self._write(history[position], position)
        self._last, self._length = newest, length
        return length - 1

    def slots(self, ids: list[str]) -> np.ndarray:
        """Slot per vehicle id, -1 for a vehicle the window never held."""
        get = self._slot_of.get
        return np.fromiter((get(vid, -1) for vid in ids), dtype=np.int64, count=len(ids))

    def _write(self, state, position: int) -> None:
        traffic, ego = state.traffic, state.ego
        slot = self._slot
        slots = np.fromiter((slot(vid, position) for vid in traffic.ids), dtype=np.int64, count=len(traffic))
        write_track_rows(self.ring, self.stamps, slots, position % self.steps, position,
                         traffic.x, traffic.y, traffic.heading, traffic.speed, ego.x, ego.y, ego.heading, ego.speed)

    def _slot(self, vid: str, position: int) -> int:
        s = self._slot_of.get(vid)
        if s is None:
            if not self._free:
                self._reclaim(position)
            s = self._slot_of[vid] = self._free.pop()
        self._last_seen[s] = position  # now, so a reclaim later in this snapshot cannot take it
        return s

    def _reclaim(self, position: int) -> None:
        """Free the slots of vehicles last seen before the window; double the ring if none is."""
        cutoff = position - self.steps + 1
        gone = [vid for vid, s in self._slot_of.items() if self._last_seen[s] < cutoff]
        for vid in gone:
            self._free.append(self._slot_of.pop(vid))
        if not self._free:
            capacity = len(self._last_seen)
            self.ring = np.concatenate([self.ring, np.zeros_like(self.ring)])
            self.stamps = np.concatenate([self.stamps, np.full_like(self.stamps, -1)])
            self._last_seen = np.concatenate([self._last_seen, np.full(capacity, -1, dtype=np.int64)])
            self._free = list(range(2 * capacity - 1, capacity - 1, -1))
