"""The mixture of experts in the loop: the network of the region the ball is in drives.

The region comes from the ball's progress along the path: its estimate is
projected on the path segments around the last waypoint reached, and the
region whose stretch holds that arc length is chosen. At a border the active
region is kept until the ball is ``hysteresis_m`` past it, so that noise on
the estimate cannot flip between two networks step by step. A region with a
polygon takes over inside its polygon. Only the active expert is evaluated,
so a control costs one network. The projection itself (on plain floats,
``BoardGeometry.nearest_arc_length``) is only done where it can matter: for a waypoint whose segments hold
no border within the hysteresis, the region follows from the waypoint alone
(precomputed), which chooses exactly what the projection would.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from actors.policy import NetworkController
from common.geometry import BoardGeometry
from common.layout import Layout
from common.files.mixture import MixtureWeights
from common.roles import Controller, StepContext


class MixtureController(Controller):
    """Drives with the expert of the current region of a :class:`MixtureWeights`."""

    name = "moe"

    def __init__(self, mixture: MixtureWeights, layout: Layout, *, inference: str = "auto", hysteresis_m: float = 0.01):
        if layout.name != mixture.board or len(layout.waypoints) != mixture.map.waypoints:
            raise ValueError(f"moe: the mixture is for board {mixture.board!r} with {mixture.map.waypoints} waypoints, "
                             f"not {layout.name!r} with {len(layout.waypoints)}; pass the matching --layout")
        self.mixture = mixture
        self.geometry = BoardGeometry(layout)
        self.hysteresis_m = hysteresis_m
        self.experts = [NetworkController(e, layout=layout, inference=inference) for e in mixture.experts]
        self.borders = np.array([self.geometry.cumulative[min(r.first, len(self.geometry.cumulative) - 1)]
                                 for r in mixture.map.regions] + [np.inf])
        self.shortcut = self._regions_without_projection()
        """Per waypoint: the region any projection on its segments falls in, or -1 where a border is within reach."""
        self.region: int | None = None
        self.switches = 0
        """Region changes since the last reset."""

    def reset(self, seed: int) -> None:
        self.region = None
        self.switches = 0
        for e in self.experts:
            e.reset(seed)

    def _segments(self, waypoint: int) -> tuple[int, int]:
        """The path segments [first, last) a position is projected on when ``waypoint`` was reached last."""
        n = len(self.geometry.path)
        return max(0, min(waypoint, n - 1) - 2), min(n, waypoint + 4)

    def _regions_without_projection(self) -> np.ndarray:
        cumulative, inner = self.geometry.cumulative, self.borders[1:-1]
        out = np.full(len(cumulative), -1)
        for waypoint in range(len(cumulative)):
            first, last = self._segments(waypoint)
            low, high = cumulative[first], cumulative[last]  # the arc lengths a projection can give
            if not np.any((inner >= low - self.hysteresis_m) & (inner <= high + self.hysteresis_m)):  # closed: t = 1 gives high
                out[waypoint] = self._region_at(0.5 * (low + high))
        return out

    def _region_at(self, arc: float) -> int:
        candidate = int(np.searchsorted(self.borders, arc, side="right") - 1)
        return min(max(candidate, 0), len(self.mixture.map.regions) - 1)

    def arc_length(self, position: np.ndarray, waypoint: int) -> float:
        """Arc length of the position's nearest projection on the segments around ``waypoint``."""
        return self.geometry.nearest_arc_length(position, *self._segments(waypoint))

    def select(self, state: np.ndarray, context: StepContext) -> int:
        regions = self.mixture.map.regions
        for i, r in enumerate(regions):
            if r.polygon and r.contains(state[:2]):
                return self._switch(i)
        known = self.shortcut[min(max(context.waypoint, 0), len(self.shortcut) - 1)]
        if known >= 0:  # no border within reach: every hysteresis band is behind or ahead
            return self._switch(int(known))
        arc = self.arc_length(state[:2], context.waypoint)
        candidate = self._region_at(arc)
        if self.region is None or candidate == self.region or regions[self.region].polygon:
            return self._switch(candidate)
        low, high = self.borders[self.region], self.borders[self.region + 1]
        if arc >= high + self.hysteresis_m or arc < low - self.hysteresis_m:
            return self._switch(candidate)
        return self.region

    def _switch(self, region: int) -> int:
        if self.region is not None and region != self.region:
            self.switches += 1
        self.region = region
        return region

    def act(self, state: np.ndarray, context: StepContext) -> np.ndarray:
        region = self.select(state, context)
        return self.experts[self.mixture.expert_of_region[region]].act(state, context)

    def rehearsal(self, state: np.ndarray, context: StepContext) -> Callable[[], object] | None:
        if self.region is None:  # the network that drives now; choosing one would move the hysteresis
            return None
        return self.experts[self.mixture.expert_of_region[self.region]].rehearsal(state, context)

    def describe(self) -> dict:
        return {"experts": len(self.experts), "regions": [r.name for r in self.mixture.map.regions],
                "inference": self.experts[0].path.name}
