"""Recent history of every vehicle the planner has seen (the CMetric window).

A bounded deque of ``WorldState``; ``long_arrays`` gives the long format
(step, id, x, y, speed, lane) that ``models.cmetric`` windows are built from.

The kept frames always lie within the last ``max_frames`` *steps* (not only the last
``max_frames`` states): a step far ahead of the others drops them, so the dense window built
from the history (``F`` frames x ``V`` vehicles) never spans more than ``max_frames`` steps,
whatever steps arrive. What enters the history is the caller's check (``planner.loop``
refuses implausible states before they get here).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from riskgame.models.scene import WorldState


class History:
    """The last ``max_frames`` states, oldest first. Not thread-safe; one per planner."""

    def __init__(self, max_frames: int):
        if max_frames < 1:
            raise ValueError("max_frames must be at least 1")
        self._frames: deque[WorldState] = deque(maxlen=max_frames)

    def push(self, state: WorldState) -> None:
        """Append a state; a state not newer than the last one resets the history (a restarted
        simulation), so the window never mixes two runs; frames ``max_frames`` or more steps
        older than ``state`` leave it."""
        frames = self._frames
        if frames and state.step <= frames[-1].step:
            frames.clear()
        oldest = state.step - frames.maxlen + 1
        while frames and frames[0].step < oldest:
            frames.popleft()
        frames.append(state)

    def clear(self) -> None:
        """Forget every frame (a new run)."""
        self._frames.clear()

    def __len__(self) -> int:
        return len(self._frames)

    def frames_of(self, vid: str) -> int:
        """How many of the kept frames contain vehicle ``vid``."""
        return sum(1 for s in self._frames if any(v.id == vid for v in s.vehicles))

    @property
    def span_s(self) -> float:
        """Time covered by the kept frames [s]."""
        if len(self._frames) < 2:
            return 0.0
        return self._frames[-1].time - self._frames[0].time

    def long_arrays(self) -> dict[str, np.ndarray]:
        """Columns step [R], id [R] (str), x, y, speed [R] (float), lane [R] (int), road [R] (int
        code of the edge, -1 when off-road) over all kept frames and vehicles."""
        codes: dict[str, int] = {}
        rows = [(s.step, v.id, v.x, v.y, v.speed, v.lane_index,
                 codes.setdefault(v.edge, len(codes)) if v.edge else -1)
                for s in self._frames for v in s.vehicles]
        if not rows:
            return {"step": np.zeros(0, int), "id": np.zeros(0, str), "x": np.zeros(0), "y": np.zeros(0),
                    "speed": np.zeros(0), "lane": np.zeros(0, int), "road": np.zeros(0, int)}
        step, ids, x, y, sp, lane, road = zip(*rows)
        return {"step": np.asarray(step, dtype=np.int64), "id": np.asarray(ids), "x": np.asarray(x, float),
                "y": np.asarray(y, float), "speed": np.asarray(sp, float), "lane": np.asarray(lane, np.int64),
                "road": np.asarray(road, np.int64)}

    @property
    def dt(self) -> float:
        return self._frames[-1].dt if self._frames else 0.1

    @property
    def last_step(self) -> int | None:
        return self._frames[-1].step if self._frames else None
