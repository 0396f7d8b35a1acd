"""How high, and how far, can the tensegrity hopper hop and still land standing?

Nothing in the project leaves the floor on purpose: the shipped policies were trained to stand and
were never asked to hop. A first probe (open-loop schedules of two symmetric
channels, native MuJoCo, a few hundred rollouts a round) lifted the foot 47.6 mm and was still
rising when it stopped, so that number says more about the probe's budget than about the robot.
This study spends the budget MJX makes cheap: thousands of batched rollouts a round.

Why these choices:
- Two symmetric channels (the four bottom cables together, the four top cables together, read from
  the MJCF's tendon sites): a vertical hop is symmetric, and eight independent open-loop channels
  tipped the robot over in the probe. What breaks the symmetry (the settled stance's small tilt, the
  float round-off) is left to the robust standing policy, kept on during the schedule with a
  feedback gain the search chooses (0: the probe's open loop; 1: policy plus schedule), because the
  policy may damp the tilt but may also resist the pumping, and which matters more is not known
  beforehand.
- The policy alone takes over a fixed time after the apex (the probe's 150 ms), or at the end of
  the schedule, so every hop ends with the landing the policy was trained for (drops of 0.02-1.5 m).
- A rollout scores its foot clearance only if it stays within the task's tilt limits all the way to
  the end; a fall scores 1000 mm less, so the search never trades a landing for height.
- The search stops each rollout `--search-stand` s after touchdown: a full 5 s stand would cost most
  of every round. The best `--candidates` rollouts of the whole search are then re-run with the full
  `--stand` s after touchdown, and the highest one that stands is the seed's result.
- A pumped hop lives on contact timing, so the MJX result (float32) is not trusted alone: the chosen
  schedule is replayed natively in float64 (`hopper_mjx.native.Episodes`) from its own drop and
  settle, deciding the same actions from the sensed observation, with the same rules in the same
  code (`track`), and both numbers are reported.
- A restart (`--refine-rounds`): in its 20 rounds the first search (seed 0) stalled, its best
  rising 0.3 mm over the last five while the elite's mean closed to within 0.3 mm of it, so the
  search is restarted around its best with the spread reset, the usual remedy for the
  cross-entropy method's early convergence.
- Two seeds: a search that finds a height only once has not found the robot's limit.
- `--goal distance`: the longest single hop in one direction (`--direction-deg`, in the stance's
  heading axes: 0 points between two frame corners, 45 at one). A forward hop cannot come from
  symmetric channels, so two more channels tilt the pull: the bottom and the top cables lengthened on
  the direction's side and shortened on the other, each in proportion to its corner's reach along the
  direction (read from the MJCF's sites). The score is the foot's displacement along the direction
  from the stance to the touchdown, the hop task's measure of a landing; a rollout that does not leave
  the floor scores `NO_HOP_PENALTY_MM` less than the same displacement made by a hop, and a fall
  FALL_PENALTY_MM less.
- `--search-cache`: one seed's search takes most of ten minutes on two cores, so each seed can be
  searched in a run of its own and the last run reuses them (the same settings, checked).

Usage: python experiments/hop_limit.py [--goal height|distance] [--direction-deg 0] [--seeds 0 1]
       [--rounds 20] [--rollouts 512] [--refine-rounds 8] [--search-cache FOLDER] [--help]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
from jax.sharding import PartitionSpec

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from hopper_mjx import cli
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import from_dict
from hopper_mjx.env import HopperEnv, HopperPhysics, State, quat_to_mat
from hopper_mjx.native import Episodes, EpisodeSpec, NativePolicy
from hopper_mjx.policy import LinearPolicy, load_policy
from hopper_mjx.render import Camera, render_frames, save_mp4
from hopper_mjx.report import provenance_here
from hopper_mjx.rollout import device_mesh

FALL_PENALTY_MM = 1000.0
"""What a rollout that leaves the tilt limits loses from its score (mm of foot clearance)."""
NO_HOP_PENALTY_MM = 500.0
"""What a standing rollout that never hopped loses from its distance score (mm)."""
TRACE_FIELDS = 20
"""A traced step: foot clearance, frame COM height, the 8 rest lengths, the 8 cable tensions, the
foot's world x and y."""

POSITIONS = ("takeoff_xy", "touchdown_xy", "last_xy")
"""The foot positions (world xy) a rollout's trackers keep: at take-off, at touchdown, at the last step."""

Rollouts = Callable[[np.ndarray], tuple[dict[str, np.ndarray], np.ndarray | None]]
"""(parameter rows) -> (their trackers, their traces or None)."""


@dataclasses.dataclass(frozen=True)
class Protocol:
    """One rollout's timing, in control steps (1 ms at the task's 1000 Hz) from the stance."""

    knot_steps: int
    knots: int
    interp: str
    schedule_steps: int
    takeover_steps: int
    apex_min: float
    flight_threshold: float
    tail_steps: int
    stand_steps: int
    max_steps: int
    block: int

    @classmethod
    def make(cls, args: argparse.Namespace, stand_s: float) -> Protocol:
        knot = round(args.knot_ms)
        schedule = round(1000 * args.schedule_s)
        if schedule % knot:
            raise SystemExit(f"--schedule-s {args.schedule_s} is not a whole number of --knot-ms {knot}")
        tail, stand, block = round(1000 * args.tail_s), round(1000 * stand_s), args.block
        total = schedule + tail + stand
        return cls(
            knot_steps=knot,
            knots=schedule // knot + 1,
            interp=args.interp,
            schedule_steps=schedule,
            takeover_steps=round(args.takeover_ms),
            apex_min=args.apex_min_mm / 1000.0,
            flight_threshold=args.flight_threshold_mm / 1000.0,
            tail_steps=tail,
            stand_steps=stand,
            max_steps=block * math.ceil(total / block),
            block=block,
        )


def along_mm(xy: Any, stance: dict[str, Any], way: np.ndarray) -> np.ndarray:
    """The foot's displacement (mm) along the world xy direction `way`, from the stance to the
    positions `xy` (..., 2)."""
    return 1000.0 * (np.asarray(xy) - np.asarray(stance["foot_xy"])) @ way


def traced_steps(trace: np.ndarray) -> int:
    """How many steps of a rollout's trace were recorded (the rest stay zero)."""
    return int(np.max(np.flatnonzero(np.any(trace != 0.0, axis=1)))) + 1


@dataclasses.dataclass(frozen=True)
class Goal:
    """What the search maximises: the apex ("height") or the hop's length along `direction` (radians
    from the heading x axis, "distance")."""

    name: str
    direction: float

    def world_direction(self, task: HopperPhysics, qpos: np.ndarray) -> np.ndarray:
        """The direction as a world xy unit vector, in the heading axes of the stance `qpos`."""
        angle = float(task.yaw(np.asarray(qpos, np.float64), np)) + self.direction
        return np.array([math.cos(angle), math.sin(angle)])

    def score_mm(self, t: dict[str, np.ndarray], stance: dict[str, Any], way: np.ndarray) -> np.ndarray:
        """The search's score (mm), less FALL_PENALTY_MM for a rollout that did not stay up to its end:
        the peak foot clearance, or the displacement at touchdown (at the end, less
        NO_HOP_PENALTY_MM, for a rollout that never hopped)."""
        stood = t["upright"] >= t["end"]
        fall = np.where(stood, 0.0, FALL_PENALTY_MM)
        if self.name == "height":
            return 1000.0 * t["peak"] - fall
        hopped = t["touchdown"] >= 0
        moved = np.where(
            hopped,
            along_mm(t["touchdown_xy"], stance, way),
            along_mm(t["last_xy"], stance, way) - NO_HOP_PENALTY_MM,
        )
        return moved - fall

    def measure_mm(self, s: dict[str, Any]) -> float:
        """A summarised rollout's result by this goal (mm)."""
        return s["clearance_mm"] if self.name == "height" else s["along_touchdown_mm"]


def channels(task: HopperPhysics, goal: Goal) -> tuple[list[str], np.ndarray]:
    """The channels and their (channels, 8) map onto the cables: the bottom and the top cables
    together, and for a distance goal the same two tilted toward the direction (each cable weighted
    by its frame corner's reach along it, the largest 1)."""
    names, mix = ["bottom cables (from n4)", "top cables (from n5)"], task.bottom_and_top_cables()
    if goal.name == "height":
        return names, mix
    corners = [
        next(s for s in ends if s not in ("n4", "n5"))
        for ends in task.interface()["action"]["cables"].values()
    ]
    xy = np.array([task.mj_model.site(c).pos[:2] for c in corners])
    reach = xy @ np.array([math.cos(goal.direction), math.sin(goal.direction)])
    reach = reach / np.max(np.abs(reach))
    degrees = f"{math.degrees(goal.direction):g} deg"
    tilted = [f"bottom cables tilted to {degrees}", f"top cables tilted to {degrees}"]
    return names + tilted, np.concatenate([mix, mix * reach])


class Measures:
    """Heights, tensions and elastic energy of a state, from `assets/hopper.xml`'s numbers; written
    once for numpy (a batch of rows) and jax.numpy (one row under vmap)."""

    def __init__(self, task: HopperPhysics):
        m = task.mj_model
        frame, leg = task.frame_body, m.body("leg").id
        self.task = task
        self.frame_qadr, self.leg_qadr = task.frame_qadr, task.leg_qadr
        self.frame_ipos, self.leg_ipos = np.array(m.body_ipos[frame]), np.array(m.body_ipos[leg])
        self.frame_mass, self.leg_mass = float(m.body_mass[frame]), float(m.body_mass[leg])
        self.mass = self.frame_mass + self.leg_mass
        self.gravity = abs(float(m.opt.gravity[2]))
        self.stiffness = float(m.actuator_gainprm[0, 0])
        self.max_tension = -float(m.actuator_forcerange[0, 0])

    def _height(self, qpos: Any, qadr: int, local: np.ndarray, xp: Any) -> Any:
        z_row = quat_to_mat(xp.moveaxis(qpos[..., qadr + 3 : qadr + 7], -1, 0), xp)[2]
        return qpos[..., qadr + 2] + xp.tensordot(local, z_row, axes=([0], [0]))

    def __call__(self, qpos: Any, ten_length: Any, act: Any, force: Any, xp: Any) -> dict[str, Any]:
        """Foot clearance (m: the foot cap's gap to the floor) and world xy, frame and robot COM
        heights (m), the largest cable tension (N) and the cables' elastic energy (J)."""
        foot = self.task.foot(qpos, xp)
        frame_z = self._height(qpos, self.frame_qadr, self.frame_ipos, xp)
        leg_z = self._height(qpos, self.leg_qadr, self.leg_ipos, xp)
        elastic = xp.clip(self.stiffness * (ten_length - act), 0.0, self.max_tension)
        return {
            "clear": foot[..., 2] - self.task.foot_radius,
            "foot_xy": foot[..., :2],
            "frame_z": frame_z,
            "com_z": (self.frame_mass * frame_z + self.leg_mass * leg_z) / self.mass,
            "tension": xp.max(xp.clip(-force, 0.0, None), axis=-1),
            "tensions": xp.clip(-force, 0.0, None),
            "elastic": xp.sum(elastic**2, axis=-1) / (2.0 * self.stiffness),
        }


def schedule(knots: Any, k: Any, p: Protocol, xp: Any) -> Any:
    """The schedule's rest-length offsets (8) at control step k: knots (..., knots, 8) every
    `knot_steps`, joined linearly or held."""
    i = xp.clip(k // p.knot_steps, 0, p.knots - 2)
    if p.interp == "constant":
        return knots[..., i, :]
    w = xp.clip((k - i * p.knot_steps) / p.knot_steps, 0.0, 1.0)
    return (1.0 - w) * knots[..., i, :] + w * knots[..., i + 1, :]


def start_tracks(m: dict[str, Any], shape: tuple[int, ...], p: Protocol, xp: Any) -> dict[str, Any]:
    """The trackers at the stance (`m`: its measures)."""

    def full(value: Any, dtype: Any) -> Any:
        return xp.full(shape, value, dtype)

    f, i, b = xp.float32 if xp is not np else np.float64, xp.int32, bool
    return {
        "prev": full(m["clear"], f),
        "peak": full(m["clear"], f),
        "k_peak": full(0, i),
        "airborne": full(m["clear"] > p.flight_threshold, b),
        "takeoff": full(-1, i),
        "apex": full(-1, i),
        "touchdown": full(-1, i),
        "handed": full(False, b),
        "frame_max": full(m["frame_z"], f),
        "com_max": full(m["com_z"], f),
        "tension_max": full(0.0, f),
        "ground_elastic": full(m["elastic"], f),
        "elastic_last": full(m["elastic"], f),
        "takeoff_elastic": full(0.0, f),
        **{key: xp.broadcast_to(m["foot_xy"], (*shape, 2)).astype(f) for key in POSITIONS},
        "end": full(p.max_steps, i),
        "upright": full(0, i),
        "finished": full(False, b),
    }


def track(
    t: dict[str, Any], k: Any, m: dict[str, Any], alive: Any, upright: Any, p: Protocol, xp: Any
) -> dict[str, Any]:
    """The trackers after control step k (the state at time k + 1), the same rules for both engines.

    Flight: the foot's clearance above `flight_threshold`. The apex: the first step, while in flight,
    at which the clearance falls from above `apex_min`. The take-off: the last lift-off before it; the
    touchdown: the first step on the ground after it; the foot's xy is kept at both and at the last
    step (`takeoff_xy`, `touchdown_xy`, `last_xy`). The policy alone takes over `takeover_steps`
    after the apex or at the schedule's end. A rollout ends `stand_steps` after its touchdown, or
    `tail_steps` after the schedule's end if it has not hopped, or when it leaves the tilt limits;
    a finished rollout's trackers stay as they were."""

    def where(c: Any, a: Any, b: Any) -> Any:
        """xp.where with a per-rollout condition that also selects (rollout, 2) positions."""
        return xp.where(xp.reshape(c, xp.shape(c) + (1,) * (xp.ndim(a) - xp.ndim(c))), a, b)

    air = m["clear"] > p.flight_threshold
    before = t["apex"] < 0
    lift = air & ~t["airborne"] & before
    apex = where(before & air & (t["prev"] > p.apex_min) & (m["clear"] < t["prev"]), k, t["apex"])
    touchdown = where((apex >= 0) & (t["touchdown"] < 0) & ~air, k + 1, t["touchdown"])
    no_hop = p.schedule_steps + p.tail_steps
    end = where(
        touchdown >= 0,
        xp.minimum(touchdown + p.stand_steps, p.max_steps),
        where(apex >= 0, p.max_steps, no_hop),
    )
    new = {
        "prev": m["clear"],
        "peak": xp.maximum(t["peak"], m["clear"]),
        "k_peak": where(m["clear"] > t["peak"], k + 1, t["k_peak"]),
        "airborne": air,
        "takeoff": where(lift, k + 1, t["takeoff"]),
        "apex": apex,
        "touchdown": touchdown,
        "handed": t["handed"]
        | (k + 1 >= p.schedule_steps)
        | ((apex >= 0) & (k + 1 >= apex + p.takeover_steps)),
        "frame_max": xp.maximum(t["frame_max"], m["frame_z"]),
        "com_max": xp.maximum(t["com_max"], m["com_z"]),
        "tension_max": xp.maximum(t["tension_max"], m["tension"]),
        "ground_elastic": where(
            before & ~air, xp.maximum(t["ground_elastic"], m["elastic"]), t["ground_elastic"]
        ),
        "elastic_last": m["elastic"],
        "takeoff_elastic": where(lift, t["elastic_last"], t["takeoff_elastic"]),
        "takeoff_xy": where(lift, m["foot_xy"], t["takeoff_xy"]),
        "touchdown_xy": where((touchdown >= 0) & (t["touchdown"] < 0), m["foot_xy"], t["touchdown_xy"]),
        "last_xy": m["foot_xy"],
        "end": end,
        "upright": upright,
        "finished": (k + 1 >= end) | ~alive,
    }
    return {key: where(t["finished"], t[key], new[key]) for key in t}


def split(theta: np.ndarray, p: Protocol, mix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameter vectors (..., knots * channels + 1) as (cable offsets (..., knots, 8), feedback gain)."""
    knots = theta[..., :-1].reshape(*theta.shape[:-1], p.knots, mix.shape[0]) @ mix
    return knots, theta[..., -1]


def make_rollouts(
    env: HopperEnv,
    policy: LinearPolicy,
    stance: State,
    a_stance: jax.Array,
    mix: np.ndarray,
    p: Protocol,
    chunk: int,
    record: bool,
) -> Rollouts:
    """A jitted (thetas) -> (trackers, traces or None) of MJX rollouts from the stance, one per row,
    split over the CPU cores (one JAX device each) and `chunk` rows at a time on each."""
    measures = Measures(env)
    mesh = device_mesh()
    steps0 = stance.steps
    m0 = measures(stance.data.qpos, stance.data.ten_length, stance.data.act, stance.data.actuator_force, jnp)
    mix_j = jnp.asarray(mix, jnp.float32)

    def one(theta: jax.Array):
        knots = theta[:-1].reshape(p.knots, mix.shape[0]) @ mix_j
        gain = theta[-1]

        def control(_, carry):
            state, t, k, buf = carry
            own = policy(state.obs)
            scheduled = gain * own + (1.0 - gain) * a_stance + schedule(knots, k, p, jnp)
            new = env.traced_step(state, jnp.where(t["handed"], own, scheduled))
            d = new.data
            m = measures(d.qpos, d.ten_length, d.act, d.actuator_force, jnp)
            t_new = track(t, k, m, ~new.done, new.steps - steps0, p, jnp)
            if record:
                row = jnp.concatenate(
                    [m["clear"][None], m["frame_z"][None], d.act, m["tensions"], m["foot_xy"]]
                )
                buf = buf.at[k].set(jnp.where(t["finished"], buf[k], row))
            return new, t_new, k + 1, buf

        def block(carry):
            return jax.lax.fori_loop(0, p.block, control, carry)

        def going(carry):
            return ~carry[1]["finished"] & (carry[2] < p.max_steps)

        buf0 = jnp.zeros((p.max_steps if record else 1, TRACE_FIELDS), jnp.float32)
        carry0 = (stance, start_tracks(m0, (), p, jnp), jnp.zeros((), jnp.int32), buf0)
        _, t, _, buf = jax.lax.while_loop(going, block, carry0)
        return t, (buf if record else None)

    def local(thetas: jax.Array):
        return jax.lax.map(one, thetas, batch_size=min(chunk, thetas.shape[0]))

    batch = PartitionSpec(mesh.axis_names[0])
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(batch,), out_specs=batch, check_vma=False)
    run = jax.jit(sharded)
    devices = mesh.devices.size

    def rollouts(thetas: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
        n = len(thetas)
        padded = devices * math.ceil(n / devices)
        rows = np.concatenate([thetas, np.repeat(thetas[-1:], padded - n, 0)]).astype(np.float32)
        t, buf = run(jnp.asarray(rows))
        t = {key: np.asarray(v)[:n] for key, v in t.items()}
        return t, (np.asarray(buf)[:n] if record else None)

    return rollouts


def cem(
    rollouts: Rollouts,
    score_mm: Callable[[dict[str, np.ndarray]], np.ndarray],
    p: Protocol,
    mix: np.ndarray,
    args: argparse.Namespace,
    seed: int,
    start: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The cross-entropy search of one seed: per round, sample, score (`score_mm`, higher is better),
    refit to the elite. Keeps the
    `--candidates` best rollouts of the whole search (by score) for the full-length check.

    With `start` (a finished search), it is the restart that answers the elite's collapse onto one
    schedule: `--refine-rounds` more rounds around that search's best, the spread reset to
    `--refine-std-mm`, keeping its candidates."""
    n_params = p.knots * mix.shape[0] + 1
    fixed_gain = None if args.feedback == "search" else float(args.feedback)
    if start is None:
        rng, rounds, stage = np.random.default_rng(seed), args.rounds, "round"
        mean = np.zeros(n_params)
        std = np.full(n_params, args.init_std_mm / 1000.0)
        std[:-1].reshape(p.knots, mix.shape[0])[:, 2:] = args.tilt_init_std_mm / 1000.0
        mean[-1], std[-1] = (0.5, 0.3) if fixed_gain is None else (fixed_gain, 0.0)
        if args.start_schedule is not None:
            knots, gain = start_schedule(Path(args.start_schedule), p)
            mean[:-1].reshape(p.knots, mix.shape[0])[:, :2] = knots
            mean[-1], std[-1] = (gain, 0.1) if fixed_gain is None else (fixed_gain, 0.0)
        best: list[tuple[float, np.ndarray]] = []
    else:
        rng, rounds, stage = np.random.default_rng([seed, 1]), args.refine_rounds, "restart round"
        mean = np.array(start["candidates"][0], np.float64)
        std = np.full(n_params, args.refine_std_mm / 1000.0)
        std[-1] = 0.05 if fixed_gain is None else 0.0
        best = list(zip(start["candidate_scores"], np.asarray(start["candidates"]), strict=True))
    low, high = (v / 1000.0 for v in args.offset_range_mm)
    elite = max(2, round(args.elite * args.rollouts))
    curve, stood_share, seconds = [], [], []
    for r in range(rounds):
        t0 = time.perf_counter()
        theta = mean + std * rng.standard_normal((args.rollouts, n_params))
        theta[:, :-1] = np.clip(theta[:, :-1], low, high)
        theta[:, -1] = np.clip(theta[:, -1], 0.0, 1.0)
        t, _ = rollouts(theta)
        score = score_mm(t)
        order = np.argsort(-score)
        top = theta[order[:elite]]
        mean = (1 - args.smoothing) * mean + args.smoothing * top.mean(0)
        std = (1 - args.smoothing) * std + args.smoothing * top.std(0)
        std[:-1] = np.maximum(std[:-1], args.std_floor_mm / 1000.0)
        best = sorted(
            best + [(float(score[i]), theta[i]) for i in order[: args.candidates]], key=lambda x: -x[0]
        )
        best = best[: args.candidates]
        curve.append(float(score[order[0]]))
        stood_share.append(float(np.mean(score > -FALL_PENALTY_MM / 2)))
        seconds.append(time.perf_counter() - t0)
        print(
            f"seed {seed} {stage} {r + 1}/{rounds}: best {curve[-1]:.1f} mm, best so far "
            f"{best[0][0]:.1f} mm, elite mean {score[order[:elite]].mean():.1f} mm, stood "
            f"{100 * stood_share[-1]:.0f}%, feedback gain {mean[-1]:.2f}, {seconds[-1]:.1f} s",
            flush=True,
        )
    return {
        "candidates": np.stack([theta for _, theta in best]),
        "candidate_scores": [s for s, _ in best],
        "curve": curve,
        "stood_share": stood_share,
        "round_s": seconds,
        "rollouts": rounds * args.rollouts,
    }


def start_schedule(path: Path, p: Protocol) -> tuple[np.ndarray, float]:
    """The symmetric channels' knots (m) and the feedback gain of the highest MJX hop in an earlier
    height study's results `path`, for the same knot layout."""
    kept = json.loads(path.read_text())["best_schedules"].values()
    best = max(kept, key=lambda b: b["mjx"]["clearance_mm"])
    knots = np.array(best["knots_mm"]) / 1000.0
    if knots.shape != (p.knots, 2) or best["interp"] != p.interp:
        raise SystemExit(f"{path}: its schedule is not {p.knots} {p.interp} knots of 2 channels")
    return knots, float(best["feedback_gain"])


SEARCH_SETTINGS = (
    "policy",
    "goal",
    "direction_deg",
    "rounds",
    "rollouts",
    "elite",
    "smoothing",
    "init_std_mm",
    "tilt_init_std_mm",
    "start_schedule",
    "std_floor_mm",
    "feedback",
    "knot_ms",
    "interp",
    "schedule_s",
    "offset_range_mm",
    "takeover_ms",
    "apex_min_mm",
    "flight_threshold_mm",
    "tail_s",
    "search_stand_s",
    "candidates",
    "settle_s",
    "drop",
    "stance_seed",
)
"""The options a seed's search depends on (`--search-cache` reuses a search only if all match)."""


def cached_search(
    args: argparse.Namespace,
    seed: int,
    name: str,
    extra: dict[str, Any],
    search: Callable[[], dict[str, Any]],
) -> dict[str, Any]:
    """A seed's search (stage `name`), timed, from `--search-cache` when it holds one of the same
    settings (SEARCH_SETTINGS and `extra`)."""
    settings = {key: getattr(args, key) for key in SEARCH_SETTINGS} | {"seed": seed} | extra
    path = None if args.search_cache is None else args.search_cache / f"{name}_seed{seed}.json"
    if path is not None and path.is_file():
        kept = json.loads(path.read_text())
        if kept["settings"] == settings:
            print(f"seed {seed}: {name} reused from {path}", flush=True)
            return kept["found"] | {"candidates": np.array(kept["found"]["candidates"]), "reused": True}
    t0 = time.perf_counter()
    found = search()
    found["search_s"] = time.perf_counter() - t0
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        saved = found | {"candidates": np.asarray(found["candidates"]).tolist()}
        path.write_text(json.dumps({"settings": settings, "found": saved}))
    return found


def summary(
    t: dict[str, Any], i: int, m0: dict[str, Any], measures: Measures, way: np.ndarray
) -> dict[str, Any]:
    """One rollout's numbers (row i of the trackers); displacements along the world direction `way`
    and across it (to its left)."""
    hopped = t["touchdown"][i] >= 0
    flight = float(t["touchdown"][i] - t["takeoff"][i]) if hopped and t["takeoff"][i] >= 0 else None
    touchdown = along_mm(t["touchdown_xy"][i], m0, way)
    return {
        "clearance_mm": 1000.0 * float(t["peak"][i]),
        "stance_clearance_mm": 1000.0 * float(m0["clear"]),
        "frame_rise_mm": 1000.0 * float(t["frame_max"][i] - m0["frame_z"]),
        "com_rise_mm": 1000.0 * float(t["com_max"][i] - m0["com_z"]),
        "apex_ms": int(t["k_peak"][i]),
        "takeoff_ms": int(t["takeoff"][i]),
        "touchdown_ms": int(t["touchdown"][i]),
        "flight_ms": flight,
        "tension_max_n": float(t["tension_max"][i]),
        "potential_gain_j": measures.mass * measures.gravity * float(t["com_max"][i] - m0["com_z"]),
        "elastic_peak_j": float(t["ground_elastic"][i]),
        "elastic_stance_j": float(m0["elastic"]),
        "elastic_takeoff_j": float(t["takeoff_elastic"][i]),
        "along_touchdown_mm": float(touchdown),
        "along_flight_mm": float(touchdown - along_mm(t["takeoff_xy"][i], m0, way)),
        "along_end_mm": float(along_mm(t["last_xy"][i], m0, way)),
        "across_touchdown_mm": float(along_mm(t["touchdown_xy"][i], m0, np.array([-way[1], way[0]]))),
        "stood": bool(hopped and t["upright"][i] >= t["end"][i]),
        "upright_ms": int(t["upright"][i]),
    }


def native_replay(
    env: HopperEnv,
    policy: LinearPolicy,
    key: jax.Array,
    thetas: np.ndarray,
    a_stance: np.ndarray,
    mix: np.ndarray,
    p: Protocol,
    settle: int,
) -> tuple[dict[str, np.ndarray], dict[str, Any], np.ndarray, np.ndarray]:
    """The schedules `thetas` natively in float64, each from its own drop (the MJX start of `key`)
    and settle under the policy: (trackers, stance measures of row 0, traces, every row's qpos at
    every step from the stance)."""
    n = len(thetas)
    start = env.reset(key)
    qpos, qvel = np.asarray(start.data.qpos, np.float64), np.asarray(start.data.qvel, np.float64)
    rows = Conditions.nominal(env.params.drop_height, n, np)
    specs = [EpisodeSpec(qpos, qvel, "agent", rows.row(i)) for i in range(n)]
    run = Episodes(env, specs, settle + p.max_steps)
    act_policy, measures = NativePolicy.of(policy), Measures(env)
    everyone = list(range(n))
    for _ in range(settle):
        deciding = run.deciding()
        run.decide(deciding, act_policy(run.sensed(deciding)))
        run.sense(run.advance())
    if not run.alive.all():
        raise SystemExit("a native settle fell before the schedule started")
    batch = run.batch

    def measured() -> dict[str, np.ndarray]:
        gather = batch.gather
        ten = np.stack([d.ten_length for d in batch.datas])
        force = np.stack([d.actuator_force for d in batch.datas])
        return measures(gather(batch.qpos, everyone), ten, run.act.copy(), force, np)

    m0 = measured()
    t = start_tracks(m0, (n,), p, np)
    knots, gain = split(thetas, p, mix)
    traces = np.zeros((n, p.max_steps, TRACE_FIELDS))
    poses = np.zeros((n, p.max_steps + 1, env.mj_model.nq))
    poses[:, 0] = batch.gather(batch.qpos, everyone)
    for k in range(p.max_steps):
        deciding = run.deciding()
        if deciding.size == 0:
            break
        own = act_policy(run.sensed(deciding))
        scheduled = gain[deciding, None] * own + (1.0 - gain[deciding, None]) * a_stance
        scheduled = scheduled + schedule(knots[deciding], k, p, np)
        run.decide(deciding, np.where(t["handed"][deciding, None], own, scheduled))
        stepped = run.advance()
        m = measured()
        live = ~t["finished"]
        traces[live, k] = np.concatenate(
            [m["clear"][:, None], m["frame_z"][:, None], run.act, m["tensions"], m["foot_xy"]], axis=1
        )[live]
        poses[live, k + 1] = batch.gather(batch.qpos, everyone)[live]
        t = track(t, k, m, run.alive.copy(), run.steps - settle, p, np)
        run.alive &= ~t["finished"]
        run.sense(stepped)
    stance = {k_: float(v[0]) for k_, v in m0.items() if np.ndim(v) == 1}
    stance["foot_xy"] = m0["foot_xy"][0].tolist()
    return t, stance, traces, poses


def settle_stance(env: HopperEnv, policy: LinearPolicy, key: jax.Array, steps: int) -> State:
    """The stance every MJX rollout starts from: the drop of `key` under the policy, `steps` later."""

    def body(state, _):
        return env.traced_step(state, policy(state.obs)), None

    state, _ = jax.jit(lambda s: jax.lax.scan(body, s, None, length=steps))(env.reset(key))
    if bool(state.done):
        raise SystemExit("the robust policy fell while settling: no stance")
    return state


def video(env: HopperEnv, result: dict[str, Any], path: Path) -> None:
    """The native replay of a seed's best schedule from the stance to the end of its stand, in real
    time at 25 fps, the camera fixed on the stance's foot so that a hop's travel shows."""
    every = 40
    trace = result["native_trace"]
    steps = traced_steps(trace)
    poses, rest = result["native_poses"][1 : steps + 1 : every], trace[:steps:every, 2:10]
    x, y = result["native_stance"]["foot_xy"]
    camera = Camera(distance=0.6, elevation=-3.0, lookat=(float(x), float(y), 0.12))
    frames = render_frames(env.mj_model, poses, rest, camera=camera, width=480, height=360)
    save_mp4(path, frames, fps=1000.0 / every)


def cable_groups(names: list[str], mix: np.ndarray, goal: Goal) -> list[tuple[str, np.ndarray]]:
    """The cables the figure draws together: the bottom and the top ones, or for a distance goal
    each of those split into the direction's side (front) and the other (back)."""
    if goal.name == "height":
        return [(names[c], mix[c] > 0) for c in range(2)]
    groups = []
    for c, level in enumerate(("bottom", "top")):
        groups.append((f"{level} cables, front", (mix[c] > 0) & (mix[c + 2] > 0.5)))
        groups.append((f"{level} cables, back", (mix[c] > 0) & (mix[c + 2] < -0.5)))
    return groups


def figure(
    path: Path,
    results: dict[int, dict[str, Any]],
    best_seed: int,
    groups: list[tuple[str, np.ndarray]],
    goal: Goal,
    takeover_ms: float,
    schedule_ms: float,
    stand_s: float,
) -> None:
    """The best schedule's clearance (and for a distance goal the foot's way along the direction),
    rest lengths and tensions (MJX and native) up to shortly after the landing, and the search's
    best score per round for every seed."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 13))
    res = results[best_seed]
    colours = ("tab:red", "tab:orange", "tab:green", "tab:olive")[:: 1 if len(groups) == 4 else 2]
    engines = [e for e in ("mjx", "native") if f"{e}_trace" in res]
    touchdown = max(res[e]["touchdown_ms"] for e in engines)
    shown = (touchdown if touchdown > 0 else len(res["mjx_trace"])) + 600
    way_axis = axes[0].twinx() if goal.name == "distance" else None
    for engine, style in zip(engines, ("-", "--"), strict=False):
        trace, s = res[f"{engine}_trace"], res[engine]
        end = min(traced_steps(trace), shown)
        ms = np.arange(1, end + 1)
        clear = 1000.0 * trace[:end, 0]
        stood = "stood" if s["stood"] else "did not stand"
        label = f"{engine}: apex {s['clearance_mm']:.1f} mm at {s['apex_ms']} ms; {stood} {stand_s:g} s"
        axes[0].plot(ms, clear, style, color="k", lw=1.2, label=label)
        if way_axis is not None:
            along = along_mm(trace[:end, 18:20], res[f"{engine}_stance"], res[f"{engine}_way"])
            way_axis.plot(
                ms,
                along,
                style,
                color="tab:blue",
                lw=1.2,
                label=f"{engine}: foot along the direction, {s['along_touchdown_mm']:.1f} mm at touchdown",
            )
        for (name, cables), colour in zip(groups, colours, strict=True):
            rest = 1000.0 * trace[:end, 2:10][:, cables].mean(1)
            axes[1].plot(ms, rest, style, color=colour, lw=1.2, label=f"{name}, {engine}")
            tension = trace[:end, 10:18][:, cables].max(1)
            axes[2].plot(ms, tension, style, color=colour, lw=1.0, label=f"{name} (largest), {engine}")
    apex = res["mjx"]["apex_ms"]
    alone = min(apex + takeover_ms, schedule_ms)
    for i, ax in enumerate(axes[:3]):
        ax.axvline(apex, color="grey", lw=0.8, ls=":", label="MJX apex" if i == 0 else None)
        ax.axvline(
            alone, color="tab:purple", lw=0.8, ls="-.", label="the policy alone from here" if i == 0 else None
        )
        ax.set_xlim(0, shown)
        ax.set_xlabel("time since the schedule started (ms)")
    axes[2].set_xlabel(
        f"time since the schedule started (ms); the rest of the {stand_s:g} s stand after landing not shown"
    )
    if goal.name == "height":
        axes[0].axhline(47.6, color="tab:blue", lw=0.8, ls=":", label="the earlier probe's 47.6 mm")
        axes[3].axhline(47.6, color="tab:blue", lw=0.8, ls=":", label="probe, 47.6 mm")
    axes[0].axhline(0.0, color="grey", lw=0.6)
    axes[0].set_ylabel("foot clearance (mm)")
    gain = res["theta"][-1]
    aim = "" if goal.name == "height" else f", toward {math.degrees(goal.direction):g} deg"
    axes[0].set_title(
        f"seed {best_seed}'s best schedule (feedback gain {gain:.2f}{aim}), from the settled stance"
    )
    axes[1].set_ylabel("rest length, mean of\nthe group's cables (mm)")
    axes[2].set_ylabel("cable tension (N)")
    axes[2].axhline(300.0, color="grey", lw=0.6, ls=":")
    for ax in axes[:3]:
        ax.legend(fontsize=8, loc="upper left")
    if way_axis is not None:
        way_axis.set_ylabel("foot displacement along\nthe direction (mm)", color="tab:blue")
        way_axis.legend(fontsize=8, loc="upper right")
    for seed, r in results.items():
        rounds = np.arange(1, len(r["search"]["curve"]) + 1)
        axes[3].plot(rounds, r["search"]["curve"], "o-", ms=3, label=f"seed {seed}")
    restart = next((r["search"]["restart_at"] for r in results.values() if "restart_at" in r["search"]), None)
    if restart is not None:
        axes[3].axvline(restart + 0.5, color="grey", lw=0.8, ls="--", label="restart around the best")
    axes[3].set_ylim(bottom=0.0)
    axes[3].xaxis.get_major_locator().set_params(integer=True)
    axes[3].set_xlabel("round")
    measure = "foot clearance" if goal.name == "height" else "displacement at touchdown"
    axes[3].set_ylabel(f"best score of the round\n({measure}, mm; MJX search)")
    axes[3].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


DISTANCE_COLUMNS = [
    "foot displacement along the direction at touchdown (mm)",
    "of it in flight (mm)",
    "sideways at touchdown (mm)",
    "along the direction at the end of the stand (mm)",
]
"""The distance goal's columns, after the rollouts used."""


def row(seed: int, engine: str, rollouts: int | None, s: dict[str, Any], goal: Goal) -> list[Any]:
    moved = (
        []
        if goal.name == "height"
        else [
            round(s[key], 1)
            for key in ("along_touchdown_mm", "along_flight_mm", "across_touchdown_mm", "along_end_mm")
        ]
    )
    return [
        seed,
        engine,
        rollouts,
        *moved,
        round(s["clearance_mm"], 1),
        round(s["frame_rise_mm"], 1),
        None if s["flight_ms"] is None else round(s["flight_ms"]),
        round(s["tension_max_n"], 1),
        f"{s['potential_gain_j']:.1f} / {s['elastic_peak_j']:.1f} "
        f"({s['elastic_stance_j']:.1f} at the stance)",
        "yes" if s["stood"] else "no",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--policy", default="policies/robust.npz", help="the standing policy")
    parser.add_argument(
        "--goal", choices=("height", "distance"), default="height", help="the apex, or one hop's length"
    )
    parser.add_argument(
        "--direction-deg", type=float, default=0.0, help="a distance goal's direction, heading axes"
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="one search per seed")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--rollouts", type=int, default=512, help="rollouts a round")
    parser.add_argument("--elite", type=float, default=0.1, help="share of a round refitted to")
    parser.add_argument("--smoothing", type=float, default=0.7, help="weight of the elite in the refit")
    parser.add_argument("--init-std-mm", type=float, default=10.0, help="first round's spread of a knot")
    parser.add_argument(
        "--tilt-init-std-mm", type=float, default=2.0, help="first round's spread of a tilted channel's knot"
    )
    parser.add_argument("--std-floor-mm", type=float, default=1.0)
    parser.add_argument(
        "--start-schedule",
        help="a height study's results file: the search starts around its highest hop's schedule",
    )
    parser.add_argument(
        "--feedback",
        default="search",
        help="the policy's weight during the schedule: a number in [0, 1] or 'search'",
    )
    parser.add_argument("--knot-ms", type=float, default=50.0)
    parser.add_argument("--interp", choices=("linear", "constant"), default="linear")
    parser.add_argument("--schedule-s", type=float, default=1.0)
    parser.add_argument(
        "--offset-range-mm",
        type=float,
        nargs=2,
        default=[-60.0, 40.0],
        help="bounds of a knot's rest-length offset",
    )
    parser.add_argument(
        "--takeover-ms", type=float, default=150.0, help="the policy alone from this long after the apex"
    )
    parser.add_argument(
        "--apex-min-mm", type=float, default=5.0, help="smallest clearance that counts as a hop"
    )
    parser.add_argument(
        "--flight-threshold-mm", type=float, default=0.5, help="clearance that counts as flight"
    )
    parser.add_argument("--tail-s", type=float, default=0.5, help="time after the schedule to hop and land")
    parser.add_argument("--search-stand-s", type=float, default=0.5, help="stand after touchdown, search")
    parser.add_argument("--stand-s", type=float, default=5.0, help="stand after touchdown, the check")
    parser.add_argument(
        "--refine-rounds", type=int, default=8, help="restart rounds around the search's best (0: none)"
    )
    parser.add_argument("--refine-std-mm", type=float, default=4.0, help="the restart's spread of a knot")
    parser.add_argument("--candidates", type=int, default=8, help="best rollouts re-run for the full stand")
    parser.add_argument("--settle-s", type=float, default=3.0)
    parser.add_argument("--drop", type=float, default=0.1, help="drop height of the stance's episode (m)")
    parser.add_argument("--stance-seed", type=int, default=0, help="seed of that drop's start")
    parser.add_argument("--chunk", type=int, default=128, help="rows stepped together on each core")
    parser.add_argument("--block", type=int, default=25, help="control steps between end checks")
    parser.add_argument(
        "--out",
        help="results file (default docs/results/hop_limit.json, or hop_limit_distance_<deg>deg.json)",
    )
    parser.add_argument("--figure", help="figure (default: the results file's name, .png)")
    parser.add_argument(
        "--video", help="MP4 of the best native replay (default: the results file's name, .mp4)"
    )
    parser.add_argument("--no-native", action="store_true", help="skip the native replay")
    parser.add_argument(
        "--search-cache",
        type=Path,
        help="folder keeping each seed's search: a later run with the same settings reuses it (so two "
        "seeds can be searched in two shorter runs)",
    )
    args = parser.parse_args()
    if args.feedback != "search" and not 0.0 <= float(args.feedback) <= 1.0:
        parser.error("--feedback must be 'search' or a number in [0, 1]")
    stem = "hop_limit" if args.goal == "height" else f"hop_limit_distance_{args.direction_deg:g}deg"
    args.out = Path(args.out or f"docs/results/{stem}.json")
    args.figure = Path(args.figure or args.out.with_suffix(".png"))
    args.video = Path(args.video or args.out.with_suffix(".mp4"))
    goal = Goal(args.goal, math.radians(args.direction_deg))
    cli.prepare_jax("all")
    wall0 = time.perf_counter()
    policy, raw = load_policy(args.policy)
    env = HopperEnv(dataclasses.replace(from_dict(raw).env, drop_height=args.drop))
    if env.action_repeat != 1:
        raise SystemExit("the protocol counts 1 ms control steps: the policy must run at 1000 Hz")
    search_p, check_p = Protocol.make(args, args.search_stand_s), Protocol.make(args, args.stand_s)
    settle = round(1000 * args.settle_s)
    if settle + check_p.max_steps >= env.params.horizon_steps:
        raise SystemExit("settle + schedule + stand runs past the task's horizon")
    names, mix = channels(env, goal)
    key = jax.random.PRNGKey(args.stance_seed)
    t0 = time.perf_counter()
    stance = settle_stance(env, policy, key, settle)
    a_stance = policy(stance.obs)
    measures = Measures(env)
    d = stance.data
    m0 = {
        k: float(v) if k != "foot_xy" else np.asarray(v, np.float64).tolist()
        for k, v in measures(d.qpos, d.ten_length, d.act, d.actuator_force, jnp).items()
        if k != "tensions"
    }
    way = goal.world_direction(env, np.asarray(d.qpos))
    leg_tilt, frame_tilt = (math.degrees(float(a)) for a in env.tilts(d))
    print(
        f"stance after {args.settle_s:g} s ({time.perf_counter() - t0:.1f} s): foot clearance "
        f"{1000 * m0['clear']:.2f} mm, leg tilt {leg_tilt:.3f} deg, frame tilt {frame_tilt:.3f} deg, "
        f"elastic energy {m0['elastic']:.2f} J, largest tension {m0['tension']:.1f} N",
        flush=True,
    )
    search = make_rollouts(env, policy, stance, a_stance, mix, search_p, args.chunk, record=False)
    check = make_rollouts(env, policy, stance, a_stance, mix, check_p, args.chunk, record=True)
    a_stance_np = np.asarray(a_stance, np.float64)

    def score(t: dict[str, np.ndarray]) -> np.ndarray:
        return goal.score_mm(t, m0, way)

    results: dict[int, dict[str, Any]] = {}
    for seed in args.seeds:
        first = cached_search(
            args, seed, "search", {}, lambda s=seed: cem(search, score, search_p, mix, args, s)
        )
        found = first
        if args.refine_rounds > 0:
            extra = {"refine_rounds": args.refine_rounds, "refine_std_mm": args.refine_std_mm}
            again = cached_search(
                args,
                seed,
                "restart",
                extra,
                lambda s=seed, f=first: cem(search, score, search_p, mix, args, s, f),
            )
            found = again | {
                "curve": first["curve"] + again["curve"],
                "round_s": first["round_s"] + again["round_s"],
                "rollouts": first["rollouts"] + again["rollouts"],
                "reused": first.get("reused", False) or again.get("reused", False),
                "restart_at": len(first["curve"]),
            }
        search_s = first["search_s"] + (found["search_s"] if args.refine_rounds > 0 else 0.0)
        t, traces = check(found["candidates"])
        sums = [summary(t, i, m0, measures, way) for i in range(len(found["candidates"]))]
        standing = [i for i, s in enumerate(sums) if s["stood"]]
        pick = max(standing, key=lambda i: goal.measure_mm(sums[i])) if standing else 0
        print(
            f"seed {seed}: search {search_s:.0f} s; full-stand check of {len(sums)} candidates "
            f"(search scores {', '.join(f'{s:.1f}' for s in found['candidate_scores'])} mm): "
            f"{len(standing)} stood {args.stand_s:g} s, chosen #{pick}: {goal.measure_mm(sums[pick]):.1f} mm",
            flush=True,
        )
        results[seed] = {
            "search": found,
            "search_s": search_s,
            "theta": found["candidates"][pick],
            "mjx": sums[pick],
            "mjx_trace": traces[pick],
            "mjx_stance": m0,
            "mjx_way": way,
            "rollouts": found["rollouts"] + len(sums),
        }
    if not args.no_native:
        t0 = time.perf_counter()
        thetas = np.stack([results[s]["theta"] for s in args.seeds])
        t, m_native, traces, poses = native_replay(
            env, policy, key, thetas, a_stance_np, mix, check_p, settle
        )
        print(f"native replay of {len(thetas)} schedules: {time.perf_counter() - t0:.1f} s", flush=True)
        way_native = goal.world_direction(env, poses[0, 0])
        for i, seed in enumerate(args.seeds):
            results[seed]["native"] = summary(t, i, m_native, measures, way_native)
            results[seed]["native_trace"] = traces[i]
            results[seed]["native_poses"] = poses[i]
            results[seed]["native_stance"] = m_native
            results[seed]["native_way"] = way_native
    best_seed = max(args.seeds, key=lambda s: goal.measure_mm(results[s]["mjx"]))
    rows = []
    for seed in args.seeds:
        rows.append(row(seed, "MJX (float32)", results[seed]["rollouts"], results[seed]["mjx"], goal))
        if "native" in results[seed]:
            rows.append(row(seed, "native MuJoCo (float64), replay", None, results[seed]["native"], goal))
    command = " ".join(["python experiments/hop_limit.py", *sys.argv[1:]])
    reused = [seed for seed in args.seeds if results[seed]["search"].get("reused")]
    if reused:
        command += f" (the search of seed {', '.join(map(str, reused))} kept by an earlier run of its own)"
    knots_mm = {
        str(seed): {
            "feedback_gain": float(results[seed]["theta"][-1]),
            "knot_ms": args.knot_ms,
            "interp": args.interp,
            "knots_mm": (1000.0 * results[seed]["theta"][:-1].reshape(search_p.knots, len(names)))
            .round(3)
            .tolist(),
            "channels": names,
            "search_best_per_round_mm": [round(c, 2) for c in results[seed]["search"]["curve"]],
            "round_s": [round(c, 1) for c in results[seed]["search"]["round_s"]],
            "mjx": results[seed]["mjx"],
            "native": results[seed].get("native"),
        }
        for seed in args.seeds
    }
    if goal.name == "height":
        asked, cables = "How high the hopper hops", "the bottom and top cables"
    else:
        asked = f"How far one hop of the hopper goes toward {args.direction_deg:g} deg (heading axes)"
        cables = "the bottom and top cables, together and tilted toward the direction"
    out = {
        "title": (
            f"{asked} and lands standing: cross-entropy search over {args.schedule_s:g} s "
            f"schedules of {cables} ({args.interp}, knots every {args.knot_ms:g} ms) on the "
            f"robust policy's stance, {args.rollouts} MJX rollouts a round for {args.rounds} rounds"
            + (f" and {args.refine_rounds} restart rounds around the best" if args.refine_rounds else "")
            + f", the best of {args.candidates} re-run with a {args.stand_s:g} s stand, then replayed native"
        ),
        "provenance": provenance_here(command),
        "columns": [
            "seed",
            "engine",
            "rollouts used",
            *([] if goal.name == "height" else DISTANCE_COLUMNS),
            "foot clearance at apex (mm)",
            "frame COM rise (mm)",
            "flight time (ms)",
            "peak cable tension (N)",
            "potential energy gained at the COM apex / cables' peak elastic energy before take-off (J)",
            f"stood {args.stand_s:g} s after landing",
        ],
        "decimals": {
            key: 1
            for key in [
                "foot clearance at apex (mm)",
                "frame COM rise (mm)",
                "peak cable tension (N)",
                *([] if goal.name == "height" else DISTANCE_COLUMNS),
            ]
        },
        "rows": rows,
        "stance": {"mjx": m0, "native": results[args.seeds[0]].get("native_stance")},
        "best_schedules": knots_mm,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    if not args.no_native:
        groups = cable_groups(names, mix, goal)
        figure(
            args.figure,
            results,
            best_seed,
            groups,
            goal,
            args.takeover_ms,
            1000 * args.schedule_s,
            args.stand_s,
        )
        video(env, results[best_seed], args.video)
    found = [goal.measure_mm(results[seed]["mjx"]) for seed in args.seeds]
    if len(found) > 1:
        spread = (max(found) - min(found)) / max(found)
        print(
            f"seeds' MJX results {', '.join(f'{h:.1f}' for h in found)} mm: "
            f"spread {100 * spread:.1f}% of the largest"
        )
    print("| " + " | ".join(out["columns"]) + " |")
    for r in rows:
        print("| " + " | ".join("-" if c is None else str(c) for c in r) + " |")
    print(f"wrote {args.out}, {args.figure} and {args.video}; {time.perf_counter() - wall0:.0f} s in all")


if __name__ == "__main__":
    main()
