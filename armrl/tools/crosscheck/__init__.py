"""``armrl crosscheck``: armrl's dynamics and collision checks against PyBullet (and MuJoCo).

What is compared
----------------
1. **Accelerations.**  On every state the armrl trajectories below visit (at the
   start of each control step, with the torque armrl applies there), Pinocchio's
   ABA (:meth:`armrl.model.arm.Arm.forward_dynamics`) against PyBullet's
   ``ddq = M(q)^-1 (tau - h(q, dq))``, with ``M`` from ``p.calculateMassMatrix`` and
   the bias ``h`` from ``p.calculateInverseDynamics`` at zero acceleration.  The
   figure is ``max |ddq_pin - ddq_pb| / max(max |ddq_pb|, 1 rad/s^2)`` over the states.
2. **Trajectories.**  ``K`` random states (angles uniform within the joint limits,
   velocities uniform in +-2 rad/s) are run for ``T`` seconds through
   :class:`armrl.sim.batch.BatchSim` (``B = K`` lanes, default backend) and through
   ``p.stepSimulation`` with ``setTimeStep(dt)``, twice: in torque mode with the
   same random torques (piecewise constant per control period, a few rad/s^2 of
   acceleration, within the effort limits), and in position mode with the same
   random set-point changes, for which the PD law of Eq. 7 is evaluated from
   PyBullet's own state at every substep, ``tau = clip(k1 (q_t + dtheta - q) - k2 dq,
   +-effort)``, exactly as :mod:`armrl.sim.batch` does.  Both integrate semi-implicit
   Euler (velocity first, then position with the new velocity), so the two
   trajectories agree to rounding; the figure is the largest ``|q|`` (rad) and
   ``|dq|`` (rad/s) difference up to a few checkpoints (0.1 s, 0.5 s, 1 s and
   ``T``), judged up to :attr:`Tolerances.horizon` (1 s).  Chaos meter: every lane
   is run in armrl a second time from a start moved by 1e-12 rad, and the report
   gives how much that grows (``nudge_growth``); where it grows a billionfold,
   rounding alone parts any two correct simulators, and a failure says so.
   The dynamics part runs without obstacles, on a copy of the URDF whose joint
   limits are widened to +-1000 rad: the limits are events in armrl (the lane
   stops) and constraints in PyBullet, not dynamics, and would otherwise cut most
   trajectories short.  The copy also drops ``<visual>`` and the joints'
   ``<dynamics>``: armrl's model ignores URDF joint damping and friction, which
   PyBullet and MuJoCo would apply.
   A lane that still ends early (a blow-up past ``sim.max_speed``) is compared
   up to its last valid control step and counted.
3. **Collisions.**  For random configurations within the limits, armrl's coal
   checks (:meth:`~armrl.model.collision.CollisionChecker.any_collision` and
   :meth:`~armrl.model.collision.CollisionChecker.distances`) against PyBullet's
   ``p.getClosestPoints`` between each link of the arm and obstacle bodies made
   with ``p.createCollisionShape(GEOM_CYLINDER | GEOM_BOX)`` and
   ``p.createMultiBody`` at the obstacles' poses, z-extruded to
   :data:`armrl.model.collision.OBSTACLE_HEIGHT` about the arm's plane as
   :meth:`armrl.model.collision.Obstacle.geometry` does.  Configurations whose nearest
   distance is within ``band`` (1 mm) of contact in either checker are skipped;
   the others must agree on contact.  The largest distance difference between
   separated pairs is reported as well: PyBullet rounds box edges and cylinder rims
   with its 1 mm collision margin, so its distances run up to 0.83 mm long (see
   :class:`Tolerances`), which sets the band.  Scenes without obstacles (``--urdf``)
   get a few random circles and boxes in the arm's reach, drawn from the seed.
4. **MuJoCo**, when ``mujoco`` is importable (it is optional): accelerations from
   ``mj_forward``'s ``qacc`` on the same states, and the trajectories through
   ``mj_step`` with ``mjINT_EULER``, which is also semi-implicit Euler (it adds
   ``h * qacc`` to the velocity, then integrates the position with the new
   velocity; it is implicit only in joint damping, which is zeroed here).
   MuJoCo's URDF import is used as is (``mujoco.MjModel.from_xml_path``), with
   gravity set to the scene's, contacts and joint limits disabled
   (``mjDSBL_CONSTRAINT``), damping, friction loss and armature zeroed and the
   time step set to ``dt``.  A URDF MuJoCo cannot import is reported and skipped.

PyBullet settings needed
------------------------
A PyBullet copy has the URDF's dynamics only with all of: ``loadURDF(...,
useFixedBase=True, flags=URDF_USE_INERTIA_FROM_FILE)`` (else it recomputes
inertias from the collision shapes), the scene's gravity (``setGravity``), the
default velocity motors switched off (``setJointMotorControlArray(...,
VELOCITY_CONTROL, forces=0)``), linear, angular and joint damping set to 0 on
every link (PyBullet's defaults are 0.04; joint damping also comes from a URDF's
``<dynamics damping>``), and explicit zero mass and inertia on links without
``<inertial>``, which PyBullet would otherwise give 1 kg.  PyBullet clamps joint
speeds at 100 rad/s: the clamp is lifted with ``changeDynamics(maxJointVelocity=...)``
in a call of its own, because PyBullet 3.2.7 ignores ``jointDamping`` given in the
same call.  Torques are set with ``TORQUE_CONTROL`` before every ``stepSimulation``
(they hold for one step only).  ``calculateMassMatrix``, ``calculateInverseDynamics``
and ``calculateJacobian`` crash on numpy arrays: they get lists of floats.  For the
collision part the links must be loaded with ``URDF_USE_IMPLICIT_CYLINDER``: by
default PyBullet turns cylinders into convex hulls whose margin fattens them by 1 mm.

Exit status
-----------
:func:`run_crosscheck` returns a JSON-ready report whose ``"failures"`` list
names every figure above its :class:`Tolerances` entry; ``armrl crosscheck``
exits 1 when that list is not empty.  :class:`Perturbation` deliberately
breaks the PyBullet copy, so that tests can show the check is not vacuous.

Modules: :mod:`~armrl.tools.crosscheck.engines` (PyBullet and MuJoCo set up as above),
:mod:`~armrl.tools.crosscheck.inputs` (scenes, obstacles and configurations),
:mod:`~armrl.tools.crosscheck.dynamics` (parts 1, 2 and 4),
:mod:`~armrl.tools.crosscheck.collisions` (part 3), :mod:`~armrl.tools.crosscheck.report`
(tolerances, failures, the table) and :mod:`~armrl.tools.crosscheck.run` (the whole check).
"""

from armrl.tools.crosscheck.engines import WIDE_LIMIT, Bullet, MuJoCo, Perturbation, dynamics_copy
from armrl.tools.crosscheck.inputs import random_obstacles, scene_for_urdf
from armrl.tools.crosscheck.report import Tolerances, failures, format_report
from armrl.tools.crosscheck.run import run_crosscheck

__all__ = [
    "WIDE_LIMIT",
    "Bullet",
    "MuJoCo",
    "Perturbation",
    "Tolerances",
    "dynamics_copy",
    "failures",
    "format_report",
    "random_obstacles",
    "run_crosscheck",
    "scene_for_urdf",
]
