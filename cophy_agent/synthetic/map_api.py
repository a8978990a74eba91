"""nuPlan's map API over the synthetic world's map elements (global frame)."""

from __future__ import annotations

from typing import Dict, List, Sequence

import numpy as np
from shapely.geometry import LineString, Point, Polygon, box
from shapely.strtree import STRtree

from cophy_agent.navsim_api import SemanticMapLayer
from cophy_agent.synthetic import roads

LAYER_TO_SEMANTIC = {
    roads.LANE: SemanticMapLayer.LANE,
    roads.LANE_CONNECTOR: SemanticMapLayer.LANE_CONNECTOR,
    roads.INTERSECTION: SemanticMapLayer.INTERSECTION,
    roads.WALKWAY: SemanticMapLayer.WALKWAYS,
    roads.CROSSWALK: SemanticMapLayer.CROSSWALK,
    roads.STOP_LINE: SemanticMapLayer.STOP_LINE,
}


def _proximal_layers():
    """Layers nuPlan's ``get_proximal_map_objects`` accepts (it asserts on any other)."""
    L = SemanticMapLayer
    return (
        L.LANE,
        L.LANE_CONNECTOR,
        L.ROADBLOCK,
        L.ROADBLOCK_CONNECTOR,
        L.STOP_LINE,
        L.CROSSWALK,
        L.INTERSECTION,
        L.WALKWAYS,
        L.CARPARK_AREA,
    )


class BaselinePath:
    """A lane's centreline, like nuPlan's ``PolylineMapObject`` (``.linestring``, ``.length``)."""

    def __init__(self, points: np.ndarray):
        self.linestring = LineString(points)

    @property
    def length(self) -> float:
        return float(self.linestring.length)


class SyntheticMapObject:
    """A map object with nuPlan's attributes: ``id``, ``polygon`` and, for lanes, ``baseline_path``."""

    def __init__(self, element: roads.MapElement):
        self.id = element.id
        self.layer = LAYER_TO_SEMANTIC[element.layer]
        self.polygon = Polygon(element.polygon).buffer(0) if len(element.polygon) >= 3 else Polygon()
        self.baseline_path = BaselinePath(element.centerline) if element.centerline is not None else None

    def __repr__(self) -> str:
        return f"SyntheticMapObject(id={self.id!r}, layer={self.layer.name})"


class SyntheticMap:
    """Answers ``get_proximal_map_objects`` and ``get_map_object`` like nuPlan's ``AbstractMap``."""

    def __init__(self, map_name: str, elements: Sequence[roads.MapElement]):
        self.map_name = map_name
        self._by_layer: Dict[SemanticMapLayer, List[SyntheticMapObject]] = {layer: [] for layer in SemanticMapLayer}
        self._by_id: Dict[str, SyntheticMapObject] = {}
        for element in elements:
            obj = SyntheticMapObject(element)
            self._by_layer[obj.layer].append(obj)
            self._by_id[obj.id] = obj
        self._trees = {layer: STRtree([o.polygon for o in objs]) for layer, objs in self._by_layer.items() if objs}

    @property
    def available_layers(self) -> List[SemanticMapLayer]:
        return [layer for layer, objs in self._by_layer.items() if objs]

    def get_proximal_map_objects(self, point, radius: float, layers: Sequence[SemanticMapLayer]) -> Dict:
        """Objects of each layer whose polygon intersects the square of half-size ``radius`` around ``point``."""
        if radius <= 0:
            raise ValueError(f"radius must be positive, got {radius}")
        allowed = _proximal_layers()
        bad = [layer for layer in layers if layer not in allowed]
        if bad:
            raise ValueError(
                f"get_proximal_map_objects does not serve layers {[getattr(b, 'name', b) for b in bad]} "
                f"(nuPlan's map API accepts {[a.name for a in allowed]})"
            )
        patch = box(point.x - radius, point.y - radius, point.x + radius, point.y + radius)
        result = {}
        for layer in layers:
            tree = self._trees.get(layer)
            if tree is None:
                result[layer] = []
                continue
            idx = tree.query(patch, predicate="intersects")
            result[layer] = [self._by_layer[layer][i] for i in sorted(int(i) for i in idx)]
        return result

    def get_map_object(self, object_id: str, layer: SemanticMapLayer):
        """The object with ``object_id`` in ``layer``, or None (nuPlan returns None too)."""
        obj = self._by_id.get(str(object_id))
        return obj if obj is not None and obj.layer == layer else None

    def get_all_map_objects(self, point, layer: SemanticMapLayer) -> List[SyntheticMapObject]:
        """Objects of ``layer`` that contain ``point``."""
        p = Point(point.x, point.y)
        return [o for o in self._by_layer[layer] if o.polygon.contains(p)]
