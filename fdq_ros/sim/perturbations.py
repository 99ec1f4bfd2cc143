"""Perturbed worlds for the sim arm: what the deployment monitor should notice (docs/monitor.md).

Each perturbation changes the world the policy acts in without telling it: the simulator's model
(the object's mass, the grasp's friction), the arm's controller (its OSC gain), the command as executed (noise
the policy does not see), or what the sensors report (an offset on spec features). The rollout calls
`after_reset` after every reset (robosuite reloads its controllers there), `observe` on every
assembled observation and `execute` on every command before the simulator steps. `Nominal` changes
nothing. Parsed from `name=value` (`parse_perturbation`), so a study names them on its command line.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np


@dataclass
class Perturbation:
    """No change (the nominal world). Subclasses override only the hook they perturb."""

    value: float = 0.0  # the perturbation's size, in the unit its `unit` names
    name: ClassVar[str] = "nominal"
    unit: ClassVar[str] = ""
    default: ClassVar[float] = 0.0

    def after_reset(self, arm: Any, episode_rng: np.random.Generator) -> None:
        """Change the freshly reset simulator (`arm`: fdq_ros.sim.arm.RobosuiteArm)."""

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """The observation as the policy (and the node's monitor) receives it."""
        return obs

    def execute(self, action: np.ndarray) -> np.ndarray:
        """The command as the simulator executes it."""
        return action

    def describe(self) -> str:
        return "nominal" if self.name == "nominal" else f"{self.name} {self.value:g}{self.unit}"


@dataclass
class ObjectMass(Perturbation):
    """The task object's mass scaled (a heavier cube than the data's)."""

    name: ClassVar[str] = "mass"
    unit: ClassVar[str] = "x"
    default: ClassVar[float] = 10.0

    def after_reset(self, arm: Any, episode_rng: np.random.Generator) -> None:
        model, body = arm.env.sim.model, arm.env.sim.model.body_name2id(_object(arm).root_body)
        originals = _originals(arm, "body_mass", model.body_mass)
        model.body_mass[body] = originals[body] * self.value


@dataclass
class GraspFriction(Perturbation):
    """The sliding friction of the task object and of the gripper's contact geoms scaled (a slippery
    grasp). Both: MuJoCo takes the larger coefficient of two touching geoms, so the object's alone
    changes nothing while the finger pads' is higher (Panda: 2 against the cube's 1)."""

    name: ClassVar[str] = "friction"
    unit: ClassVar[str] = "x"
    default: ClassVar[float] = 0.1

    def after_reset(self, arm: Any, episode_rng: np.random.Generator) -> None:
        model = arm.env.sim.model
        originals = _originals(arm, "geom_friction", model.geom_friction)
        gripper = arm.env.robots[0].gripper
        geoms = list(_object(arm).contact_geoms)
        for g in (gripper.values() if isinstance(gripper, dict) else [gripper]):
            geoms += list(g.contact_geoms)
        for geom in geoms:
            gid = model.geom_name2id(geom)
            model.geom_friction[gid, 0] = originals[gid, 0] * self.value


@dataclass
class ControllerGain(Perturbation):
    """The OSC controller's stiffness kp scaled, kd kept critically damped (a softer arm)."""

    name: ClassVar[str] = "gain"
    unit: ClassVar[str] = "x"
    default: ClassVar[float] = 0.3

    def after_reset(self, arm: Any, episode_rng: np.random.Generator) -> None:
        for controller in arm.env.robots[0].part_controllers.values():
            if hasattr(controller, "kp") and hasattr(controller, "kd"):  # the arm's OSC, not the gripper
                # kd = 2 sqrt(kp) x damping ratio: scaling kd by sqrt(value) keeps the ratio
                controller.kp = np.asarray(controller.kp, dtype=np.float64) * self.value
                controller.kd = np.asarray(controller.kd, dtype=np.float64) * np.sqrt(self.value)


@dataclass
class CommandNoise(Perturbation):
    """Gaussian noise of std `value` on every command axis as executed, clipped to [-1, 1] (the policy
    and the monitor see the command it sent)."""

    name: ClassVar[str] = "command_noise"
    unit: ClassVar[str] = " std"
    default: ClassVar[float] = 0.5
    _rng: np.random.Generator = field(default_factory=np.random.default_rng, repr=False)

    def after_reset(self, arm: Any, episode_rng: np.random.Generator) -> None:
        self._rng = episode_rng  # seeded per episode: the same noise for the same episode

    def execute(self, action: np.ndarray) -> np.ndarray:
        return np.clip(action + self._rng.normal(0.0, self.value, size=np.shape(action)), -1.0, 1.0)


@dataclass
class SensorOffset(Perturbation):
    """A constant offset of `value` on every axis of the spec features `features` (a miscalibrated
    object tracker: the object's position and the gripper-to-object vector both read off)."""

    name: ClassVar[str] = "sensor_offset"
    unit: ClassVar[str] = " m"
    default: ClassVar[float] = 0.02
    columns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # set by `for_spec`

    def observe(self, obs: np.ndarray) -> np.ndarray:
        out = np.array(obs, copy=True)
        out[self.columns] += self.value
        return out


PERTURBATIONS: dict[str, type[Perturbation]] = {
    cls.name: cls for cls in (Perturbation, ObjectMass, GraspFriction, ControllerGain, CommandNoise, SensorOffset)}
# The object features a SensorOffset shifts, per task spec name (its tracker's reading and what is derived from it).
OFFSET_FEATURES = {"lift": ("cube_pos", "gripper_to_cube_pos"), "can": ("can_pos", "gripper_to_can_pos")}


def parse_perturbation(text: str, spec: Any) -> Perturbation:
    """`name` (its default size) or `name=value` -> a Perturbation for task spec `spec`."""
    name, sep, raw = text.partition("=")
    name = name.strip()
    if name not in PERTURBATIONS:
        raise ValueError(f"unknown perturbation {name!r}: use one of {sorted(PERTURBATIONS)}, as name or name=value")
    cls = PERTURBATIONS[name]
    try:
        value = float(raw) if sep else cls.default
    except ValueError:
        raise ValueError(f"perturbation {text!r}: the value after '=' must be a number") from None
    if cls is SensorOffset:
        features = OFFSET_FEATURES.get(spec.name, ())
        slices = spec.feature_slices
        missing = [f for f in features if f not in slices]
        if not features or missing:
            raise ValueError(f"sensor_offset: task spec {spec.name} has no object features to offset "
                             f"({list(features) or 'none known'}); known for {sorted(OFFSET_FEATURES)}")
        columns = np.concatenate([np.arange(slices[f].start, slices[f].stop) for f in features])
        return SensorOffset(value=value, columns=columns)
    return cls(value=value)


def parse_perturbations(texts: Sequence[str], spec: Any) -> list[Perturbation]:
    out = [parse_perturbation(t, spec) for t in texts if t.strip()]
    names = [p.name for p in out]
    if len(set(names)) != len(names):
        raise ValueError(f"perturbations named twice: {names}")
    return out


def _object(arm: Any) -> Any:
    """The task's object model (Lift's cube, PickPlaceCan's can)."""
    env = arm.env
    for attr in ("cube", "can", "obj"):
        if hasattr(env, attr):
            return getattr(env, attr)
    objects = getattr(env, "objects", None)
    if objects:
        return objects[getattr(env, "object_id", 0)]
    raise ValueError(f"{type(env).__name__}: no task object found to perturb")


def _originals(arm: Any, key: str, array: np.ndarray) -> np.ndarray:
    """The model's unperturbed values of `key`, remembered on the arm at first use (scales apply to them,
    not to an already scaled model)."""
    store = arm.__dict__.setdefault("_unperturbed", {})
    if key not in store:
        store[key] = np.array(array, copy=True)
    return store[key]
