"""Dropping objects on the table with pybullet until they rest.

Collision shapes are compounds of the objects' convex pieces (exact for procedural parts).
pybullet only builds compound convex shapes from mesh files, one convex hull per OBJ object,
so each body is written to a small OBJ in a per-process scratch directory. pybullet reports a
body's pose at its centre of mass, so bodies are created in their centre-of-mass frame and the
pose of the object's own frame is recovered from it.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .bullet import pybullet as pb

TABLE_HALF_SIZE = 0.5  # the paper's 1 m x 1 m workbench; top face at z = 0
TIME_STEP = 1.0 / 240.0
CHECK_EVERY = 12  # steps between rest checks
MAX_TIME = 4.0  # seconds of simulated time before giving up on rest
REST_LINEAR = 0.01  # m/s
REST_ANGULAR = 0.1  # rad/s
# Wooden and metal tools on a workbench stop rolling within a few centimetres; without some
# rolling friction and damping round handles roll for seconds of simulated time.
ROLLING_FRICTION = 0.002
SPINNING_FRICTION = 0.005
ANGULAR_DAMPING = 0.3
DENSITY = 600.0  # kg/m^3, about wood
DROP_CLEARANCE = 0.005
DROP_HEIGHT = 0.04  # extra random height of an object's lowest point above the table
PLACE_TRIES = 100  # random drop positions tried before the spread widens
SOLVER_ITERATIONS = 10  # pybullet's 50 buys nothing for objects coming to rest


@dataclass
class Body:
    """An object to drop: convex pieces in its own frame, and its centre of mass there."""

    pieces: list[np.ndarray]
    centre_of_mass: np.ndarray
    volume: float

    @property
    def radius(self) -> float:
        return float(
            max(np.linalg.norm(p - self.centre_of_mass, axis=1).max() for p in self.pieces)
        )


class Simulator:
    """One pybullet DIRECT client for this process, reset for every scene."""

    def __init__(self) -> None:
        self.client = pb.connect(pb.DIRECT)
        self.scratch = Path(tempfile.mkdtemp(prefix=f"tcgen-physics-{os.getpid()}-"))

    def settle(
        self, bodies: list[Body], rng: np.random.Generator, spread: float
    ) -> list[np.ndarray] | None:
        """Drop bodies from random poses within `spread` of the table centre; their rest poses.

        Returns world-from-object 4x4 transforms, or None if an object left the table (or did
        not come to rest), in which case the caller redraws the scene.
        """
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=TIME_STEP, numSolverIterations=SOLVER_ITERATIONS, physicsClientId=c
        )
        table = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=[TABLE_HALF_SIZE, TABLE_HALF_SIZE, 0.02], physicsClientId=c
        )
        table_id = pb.createMultiBody(0, table, basePosition=[0, 0, -0.02], physicsClientId=c)
        pb.changeDynamics(table_id, -1, lateralFriction=0.6, physicsClientId=c)

        ids = []
        for body, (position, orientation) in zip(
            bodies, _drop_poses(bodies, rng, spread), strict=True
        ):
            shape = pb.createCollisionShape(
                pb.GEOM_MESH, fileName=str(self._obj(body)), physicsClientId=c
            )
            uid = pb.createMultiBody(
                max(body.volume, 1e-7) * DENSITY,
                shape,
                basePosition=position.tolist(),
                baseOrientation=orientation.tolist(),
                physicsClientId=c,
            )
            pb.changeDynamics(
                uid,
                -1,
                lateralFriction=0.6,
                rollingFriction=ROLLING_FRICTION,
                spinningFriction=SPINNING_FRICTION,
                restitution=0.0,
                linearDamping=0.1,
                angularDamping=ANGULAR_DAMPING,
                physicsClientId=c,
            )
            ids.append(uid)

        if not self._run_until_rest(ids):
            return None
        poses = []
        for uid, body in zip(ids, bodies, strict=True):
            position, orientation = pb.getBasePositionAndOrientation(uid, physicsClientId=c)
            position = np.asarray(position)
            if position[2] < 0 or np.abs(position[:2]).max() > TABLE_HALF_SIZE:
                return None
            R = np.asarray(pb.getMatrixFromQuaternion(orientation)).reshape(3, 3)
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = position - R @ body.centre_of_mass
            poses.append(T)
        return poses

    def _run_until_rest(self, ids: list[int]) -> bool:
        c = self.client
        for _ in range(int(MAX_TIME / TIME_STEP / CHECK_EVERY)):
            for _ in range(CHECK_EVERY):
                pb.stepSimulation(physicsClientId=c)
            if all(_at_rest(uid, c) for uid in ids):
                return True
        return False

    def _obj(self, body: Body) -> Path:
        """The body's pieces as one OBJ object each, centred on its centre of mass."""
        lines, first = [], 1
        for k, piece in enumerate(body.pieces):
            lines.append(f"o piece{k}")
            lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in piece - body.centre_of_mass]
            # the convex hull is built from the vertices an object's faces use, so faces that
            # merely reference every vertex are enough
            n = len(piece)
            lines += [
                f"f {first + i} {first + (i + 1) % n} {first + (i + 2) % n}" for i in range(0, n, 3)
            ]
            first += n
        text = "\n".join(lines) + "\n"
        path = self.scratch / (hashlib.sha1(text.encode()).hexdigest() + ".obj")
        if not path.exists():
            path.write_text(text)
        return path


def _at_rest(uid: int, client: int) -> bool:
    linear, angular = pb.getBaseVelocity(uid, physicsClientId=client)
    return np.linalg.norm(linear) < REST_LINEAR and np.linalg.norm(angular) < REST_ANGULAR


def random_orientation(rng: np.random.Generator) -> np.ndarray:
    """Uniform random unit quaternion (x, y, z, w)."""
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _drop_poses(bodies: list[Body], rng: np.random.Generator, spread: float):
    """Random start poses, lowest point just above the table, side by side: bounding spheres
    apart in plan view, within `spread` of the table centre, which widens a tenth at a time
    for a body that finds no free place.

    Starting low keeps the fall (and so the simulated time to rest) short; starting side by side
    avoids explosive overlaps and leaves the parts lying apart, as on a table a robot picks from.
    """
    placed: list[tuple[np.ndarray, float]] = []
    for body in bodies:
        r = body.radius
        orientation = random_orientation(rng)
        R = np.asarray(pb.getMatrixFromQuaternion(orientation.tolist())).reshape(3, 3)
        lowest = min(float((R @ (p - body.centre_of_mass).T)[2].min()) for p in body.pieces)
        z = DROP_CLEARANCE - lowest + rng.uniform(0, DROP_HEIGHT)
        reach = spread
        while True:
            xy = next(
                (
                    xy
                    for xy in rng.uniform(-reach, reach, size=(PLACE_TRIES, 2))
                    if all(np.linalg.norm(xy - c[:2]) > r + rc for c, rc in placed)
                ),
                None,
            )
            if xy is not None:
                break
            reach *= 1.1
        centre = np.array([xy[0], xy[1], z])
        placed.append((centre, r))
        yield centre, orientation


_SIMULATOR: Simulator | None = None


def simulator() -> Simulator:
    """The process's simulator, made on first use (worker processes each get their own)."""
    global _SIMULATOR
    if _SIMULATOR is None:
        _SIMULATOR = Simulator()
    return _SIMULATOR
