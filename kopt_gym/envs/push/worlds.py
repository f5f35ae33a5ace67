"""The "real" object of the push scenes: the nominal model, or one with a reality gap.

The push benchmark asks whether a learned predictor beats a physics engine tuned to the data.
If the data come from the engine's own model class (``world="matched"``: the object differs from
the nominal model only in mass, friction and centre of mass, which the tuned engine fits), the
engine can only win. The paper's setting is a real object whose behaviour depends on what a
rigid-body model with a few parameters does not represent. ``world="gap"`` builds that object:
the data-generating scene differs from the nominal model (``assets/push/objects/*.xml``) in
ways mass, friction and centre of mass cannot absorb. Predictors, physics baselines and the
collision checker are given only the nominal model.

Differences in the ``gap`` world (every size stated; nothing here is tuned to any result):

===================  ===================================================================
all objects          contact softness: ``solref`` 20 ms (MuJoCo's default; nominal 5 ms),
                     ``solimp`` (0.8, 0.95, 2 mm) (nominal (0.9, 0.95, 1 mm)); torsional
                     friction 0.02 m (nominal 0.005); rolling friction 4x the nominal
                     (polyflap 0.0004, cylinders 0.002 m)
polyflap             base 5 mm thick (nominal 4 mm), warped: two halves each rising 1.2 deg
                     towards its outer edge, so it rests on its middle line and rocks; the flap
                     leans 4 deg outwards (an L of 94 deg); patchy friction: flap-side half of
                     the base x 1.4, far half x 0.6, flap x 1.0
cylinder             a slight cone, not a cylinder: radius 35.5 mm at body -x, 33.5 mm at +x
                     (nominal 35 mm; it rolls on a curve of about 2 m radius), 64-sided
                     convex meshes in three 4 cm sections with friction x 1.25, 1.0, 0.75
double_cylinder      large part radius 41 mm (nominal 40), small part 24 mm (nominal 25) and
                     its axis 1.5 mm off the large one's (eccentric, it wobbles); friction
                     large x 1.2, small x 0.7
===================  ===================================================================

Friction factors multiply the episode's friction coefficient (``physics["friction"]``), so that
parameter stays the object's typical friction; its hidden value is drawn as in the matched world.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from kopt_gym.errors import InvalidArgumentError
from kopt_gym.paths import PUSH_ASSETS_DIR

__all__ = ["WORLDS", "build_push_model", "check_world", "gap_friction_factors", "rest_height"]

WORLDS = ("matched", "gap")

_GAP_SOLREF = (0.02, 1.0)
_GAP_SOLIMP = (0.8, 0.95, 0.002, 0.5, 2.0)
_GAP_TORSIONAL = 0.02  # m
_GAP_ROLLING_FACTOR = 4.0
_MESH_SIDES = 64


def check_world(world: str) -> str:
    """``world`` if it is one of :data:`WORLDS`, else an error listing them."""
    if world not in WORLDS:
        raise InvalidArgumentError(f"unknown world {world!r}; valid worlds: {', '.join(WORLDS)}")
    return world


def _frustum(r0: float, r1: float, x0: float, x1: float, offset=(0.0, 0.0)) -> np.ndarray:
    """``(2 S, 3)`` vertices of a frustum along the body x axis (m): radius ``r0`` at ``x0``,
    ``r1`` at ``x1``, axis shifted by ``offset`` in (y, z)."""
    angle = np.linspace(0.0, 2.0 * math.pi, _MESH_SIDES, endpoint=False)
    ring = np.stack([np.cos(angle), np.sin(angle)], axis=1)  # (S, 2)
    rings = []
    for x, r in ((x0, r0), (x1, r1)):
        yz = r * ring + np.asarray(offset)
        rings.append(np.column_stack([np.full(_MESH_SIDES, x), yz]))
    return np.concatenate(rings)


def _replace_geoms(spec: mujoco.MjSpec, parts: list[dict]) -> None:
    """Delete the object's geoms and add collision and visual geoms for ``parts``.

    Each part: ``name``, ``mass`` (kg), ``friction_factor`` and either ``box`` (half sizes,
    ``pos``, optional ``euler`` deg) or ``mesh`` (vertices ``(V, 3)`` in the body frame).
    """
    body = spec.body("object")
    template = next(g for g in body.geoms if g.contype != 0)
    friction = np.array(template.friction, dtype=float)
    collision_class = template.classname
    visual_class = next(g for g in body.geoms if g.contype == 0).classname
    material = next(g for g in body.geoms if g.contype == 0).material
    for geom in list(body.geoms):
        spec.delete(geom)
    for part in parts:
        kwargs: dict = {}
        if "mesh" in part:
            mesh = spec.add_mesh()
            mesh.name = f"{part['name']}_mesh"
            mesh.uservert = np.asarray(part["mesh"], dtype=np.float32).ravel()
            kwargs.update(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name)
        else:
            kwargs.update(type=mujoco.mjtGeom.mjGEOM_BOX, size=part["box"], pos=part["pos"])
            if "euler" in part:
                quat = np.zeros(4)
                mujoco.mju_euler2Quat(quat, np.radians(part["euler"]), "xyz")
                kwargs["quat"] = quat
        geom = body.add_geom(default=collision_class, name=part["name"], mass=part["mass"],
                             **kwargs)  # fmt: skip
        geom.friction = friction * np.array([part["friction_factor"], 1.0, 1.0])
        visual = body.add_geom(default=visual_class, name=f"{part['name']}_visual", **kwargs)
        visual.material = material


def _gap_parts(object_name: str) -> list[dict]:
    if object_name == "polyflap":
        tilt = 1.2  # deg, each base half rises towards its outer edge
        base_half = (0.025, 0.05, 0.0025)
        lift = 0.025 * math.sin(math.radians(tilt))
        flap_lean = 4.0  # deg outwards, about the joint edge at x = -0.05
        lean = math.radians(flap_lean)
        # The flap stands on the raised outer edge of its base half.
        flap_centre = (-0.05 + 0.0025 - 0.05 * math.sin(lean), 0.0,
                       -0.05 + 2.0 * lift + 0.05 * math.cos(lean))  # fmt: skip
        return [
            {"name": "object_base_flapside", "box": base_half, "pos": (-0.025, 0.0, -0.0475 + lift),
             "euler": (0.0, tilt, 0.0), "mass": 0.02, "friction_factor": 1.4},
            {"name": "object_base_far", "box": base_half, "pos": (0.025, 0.0, -0.0475 + lift),
             "euler": (0.0, -tilt, 0.0), "mass": 0.02, "friction_factor": 0.6},
            {"name": "object_flap", "box": (0.0025, 0.05, 0.05), "pos": flap_centre,
             "euler": (0.0, -flap_lean, 0.0), "mass": 0.04, "friction_factor": 1.0},
        ]  # fmt: skip
    if object_name == "cylinder":
        r0, r1, x0, x1 = 0.0355, 0.0335, -0.06, 0.06
        edges = np.linspace(x0, x1, 4)
        radius = np.interp(edges, (x0, x1), (r0, r1))
        return [
            {"name": f"object_section{i}", "mesh": _frustum(radius[i], radius[i + 1], edges[i],
             edges[i + 1]), "mass": 0.2 / 3, "friction_factor": factor}
            for i, factor in enumerate((1.25, 1.0, 0.75))
        ]  # fmt: skip
    if object_name == "double_cylinder":
        return [
            {"name": "object_large", "mesh": _frustum(0.041, 0.041, -0.06, 0.0), "mass": 0.14,
             "friction_factor": 1.2},
            {"name": "object_small", "mesh": _frustum(0.024, 0.024, 0.0, 0.06, (0.0015, 0.0)),
             "mass": 0.06, "friction_factor": 0.7},
        ]  # fmt: skip
    raise InvalidArgumentError(f"no reality gap defined for {object_name!r}")


def build_push_model(scene_file: str, object_name: str, world: str = "matched") -> mujoco.MjModel:
    """The compiled push scene of ``object_name`` in ``world`` (see the module docstring).

    Args:
        scene_file: the nominal scene in ``assets/push``, e.g. ``"scene_cylinder.xml"``.
        object_name: the push object (for its reality gap).
        world: ``"matched"`` (the nominal model) or ``"gap"``.
    """
    check_world(world)
    path = PUSH_ASSETS_DIR / scene_file
    if world == "matched":
        return mujoco.MjModel.from_xml_path(str(path))
    spec = mujoco.MjSpec.from_file(str(path))
    _replace_geoms(spec, _gap_parts(object_name))
    for geom in spec.body("object").geoms:
        if geom.contype == 0:
            continue
        geom.solref = _GAP_SOLREF
        geom.solimp = _GAP_SOLIMP
        friction = np.array(geom.friction, dtype=float)
        friction[1] = _GAP_TORSIONAL
        friction[2] *= _GAP_ROLLING_FACTOR
        geom.friction = friction
    return spec.compile()


def gap_friction_factors(object_name: str, world: str) -> dict[str, float]:
    """Friction factor per collision geom name of the object in ``world`` (empty: all 1)."""
    if world == "matched":
        return {}
    return {part["name"]: part["friction_factor"] for part in _gap_parts(object_name)}


def rest_height(object_name: str, world: str, nominal: float) -> float:
    """Height of the body origin above the table at rest, m (the gap changes some radii)."""
    if world == "gap" and object_name == "double_cylinder":
        return 0.041  # the larger radius of the gap's large part
    if world == "gap" and object_name == "cylinder":
        return 0.0355  # the cone's larger end; it settles by < 1 mm
    return nominal
