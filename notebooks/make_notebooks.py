"""Writes the notebooks from the cells below, without outputs, so they are reviewed (and linted) as code;
with --execute, also runs each one top to bottom with its full settings and writes the executed copy,
figures included, to docs/notebooks/ (what a reader sees on the web without running anything).

    python notebooks/make_notebooks.py [--execute [NAME.ipynb ...]]

Each notebook has one cell starting `# SMALL`: the test suite swaps it for smaller settings.
"""

import sys
from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent
PUBLISHED = HERE.parent / "docs" / "notebooks"

SETUP = """\
import os

os.environ.setdefault("MUJOCO_GL", "egl")
"""

MODEL = [
    (
        "md",
        "# The tensegrity hopper model\n\nLoad the MJCF, render it, read its cables, and drop it with zero "
        "action: it lands, bounces and falls over within a second, which is what a policy must prevent.",
    ),
    ("code", SETUP),
    (
        "code",
        """\
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import mujoco
import numpy as np

from hopper_mjx import EnvParams, HopperEnv
from hopper_mjx.render import render_frames
""",
    ),
    ("code", "# SMALL\nDROP_STEPS = 1500"),
    (
        "code",
        """\
env = HopperEnv(EnvParams())
m = env.mj_model
d = mujoco.MjData(m)
mujoco.mj_resetDataKeyframe(m, d, m.key("drop").id)
mujoco.mj_forward(m, d)
plt.imshow(render_frames(m, [d.qpos], [d.act], width=320, height=320)[0])
plt.axis("off")
""",
    ),
    (
        "md",
        "## Cables\nEach cable is a tendon with a rest-length actuator: tension = k (length - l0) + c "
        "d(length)/dt while stretched, zero when slack, capped at 300 N. At the start each carries 120 N.",
    ),
    (
        "code",
        """\
for i in range(m.ntendon):
    tension = -d.actuator_force[i]
    print(f"{m.tendon(i).name}: length {d.ten_length[i]:.4f} m, rest {d.act[i]:.4f} m, {tension:.1f} N")
""",
    ),
    ("md", "## A drop with zero action"),
    (
        "code",
        """\
def body(s, _):
    s = env.step(s, jnp.zeros(env.action_size))
    leg, frame = env.tilts(s.data)
    return s, (s.data.qpos[9], jnp.degrees(leg), jnp.degrees(frame))


run = jax.jit(lambda s: jax.lax.scan(body, s, None, DROP_STEPS))
state, (leg_z, leg_tilt, frame_tilt) = run(env.reset(jax.random.PRNGKey(0)))
t = np.arange(DROP_STEPS) * env.dt * env.action_repeat
fig, ax = plt.subplots(1, 2, figsize=(10, 3))
ax[0].plot(t, leg_z)
ax[0].set(xlabel="s", ylabel="leg centre height (m)")
ax[1].plot(t, leg_tilt, label="leg")
ax[1].plot(t, frame_tilt, label="frame")
ax[1].set(xlabel="s", ylabel="tilt (deg)")
ax[1].legend()
print("episode ends after", int(state.steps) * env.dt, "s")
""",
    ),
]

TRAIN = [
    (
        "md",
        "# Train, evaluate, render\n\nA short ARS run from `experiments/configs/quick.json`, its learning "
        "curve, and the trained policy loaded back from its file, evaluated on seeded drops and rendered.",
    ),
    ("code", SETUP),
    (
        "code",
        """\
import dataclasses
import tempfile
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np

from hopper_mjx.conditions import Conditions
from hopper_mjx.config import load
from hopper_mjx.policy import LinearPolicy, load_policy
from hopper_mjx.render import render_frames
from hopper_mjx.train import build, train
""",
    ),
    ("code", "# SMALL\nITERATIONS = 30\nEVAL_EPISODES = 10"),
    (
        "code",
        """\
root = Path.cwd() if (Path.cwd() / "experiments").exists() else Path.cwd().parent
quick = load(root / "experiments" / "configs" / "quick.json")
# Training evaluates EVAL_EPISODES too, so the evaluation below reuses its compiled program.
evaluation = dataclasses.replace(quick.evaluation, episodes=EVAL_EPISODES)
cfg = dataclasses.replace(quick, iterations=ITERATIONS, evaluation=evaluation)
run = Path(tempfile.mkdtemp()) / "quick"
rows = train(cfg, run)
plt.plot([r["episodes"] for r in rows], [r["training/mean_length_s"] for r in rows])
plt.xlabel("episodes")
plt.ylabel("mean episode length (s)")
""",
    ),
    (
        "code",
        """\
policy, config = load_policy(run / "policy_final.npz")
env, _, evaluate = build(cfg)
conditions = Conditions.nominal(cfg.env.drop_height, EVAL_EPISODES, np)
key = jax.random.PRNGKey(7)
learned = np.asarray(evaluate(policy, key, conditions)[0]) * env.dt  # (lengths, returns)
zero = np.asarray(evaluate(LinearPolicy.zero(), key, conditions)[0]) * env.dt
print(f"learned: {learned.mean():.2f} s mean, zero policy: {zero.mean():.2f} s mean")
""",
    ),
    (
        "code",
        """\
def body(s, _):
    s = env.step(s, policy(s.obs))
    return s, (s.data.qpos, s.data.act)


_, (qpos, act) = jax.jit(lambda s: jax.lax.scan(body, s, None, 1000))(env.reset(key))
every = 200
qpos, act = np.asarray(qpos)[::every], np.asarray(act)[::every]
frames = render_frames(env.mj_model, qpos, act, width=240, height=240)
fig, axes = plt.subplots(1, len(frames), figsize=(3 * len(frames), 3))
for i, (ax, frame) in enumerate(zip(axes, frames, strict=True)):
    ax.imshow(frame)
    ax.set_title(f"{i * every * env.dt:.1f} s")
    ax.axis("off")
""",
    ),
]


ROBUST = [
    (
        "md",
        "# Two policies side by side: the paper's and the robust one\n\n`policies/paper.npz` was trained on "
        "the paper's task (1 m drop, 1000 Hz); `policies/robust.npz` under randomised conditions (drop "
        "height, control rate, pushes, model parameters, sensor noise and latency: "
        "`experiments/configs/robust.json`), then with a push in every rollout "
        "(`experiments/configs/robust_stage2.json`, started from the first stage's "
        "`policies/robust_stage1.npz`). Both are one static linear map W from 44 observations to 8 "
        "cable targets. Below: one drop of each, phase by phase; cable tensions and rest lengths over time; "
        "and how often each stands as the conditions get harder.",
    ),
    ("code", SETUP),
    (
        "code",
        """\
import dataclasses
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np

from hopper_mjx import evaluate as ev
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import from_dict
from hopper_mjx.env import HopperEnv, quat_to_mat
from hopper_mjx.policy import load_policy

root = Path.cwd() if (Path.cwd() / "policies").exists() else Path.cwd().parent
policies = {name: load_policy(root / "policies" / f"{name}.npz") for name in ("paper", "robust")}
params = from_dict(policies["paper"][1]).env
assert params == from_dict(policies["robust"][1]).env  # the same task: one environment serves both
""",
    ),
    ("code", "# SMALL\nSECONDS = 3.0\nEPISODES = 20\nHORIZON_STEPS = 20000"),
    (
        "md",
        "## One drop, phase by phase\n\nThe same seeded 1 m drop for both policies, every control step: "
        "the fall (foot above the floor), the impact (foot down, centre still moving down), the rebound "
        "(centre moving up) and the stance. Tensions are the cables' pull (MuJoCo's actuator force, "
        "negated); rest lengths are the policy's commands as the motors have followed them.",
    ),
    (
        "code",
        """\
env = HopperEnv(params)
steps = round(SECONDS / env.dt)
foot_local = env.mj_model.site("n4").pos
foot_radius = env.mj_model.geom("n4").size[0]
leg_vz = env.mj_model.joint("leg").dofadr[0] + 2  # the leg's vertical velocity in qvel


@jax.jit
def trace(policy):
    def body(s, _):
        s = env.step(s, policy(s.obs))
        return s, (s.data.qpos, s.data.qvel, s.data.act, -s.data.actuator_force, s.done)

    return jax.lax.scan(body, env.reset(jax.random.PRNGKey(0)), None, steps)[1]


def foot_gap(qpos):
    # Height of the foot cap's lowest point above the floor (m), per step.
    leg = qpos[:, env.leg_qadr : env.leg_qadr + 7]
    return np.array([p[2] + (quat_to_mat(p[3:], np) @ foot_local)[2] - foot_radius for p in leg])


def phases(qvel, gap):
    # Steps of the touchdown, of the deepest point (centre stops moving down), of the rebound's top.
    touch = int(np.argmax(gap <= 1e-3))
    vz = qvel[:, leg_vz]
    bottom = touch + int(np.argmax(vz[touch:] >= 0))
    top = bottom + int(np.argmax(vz[bottom:] <= 0))
    return touch, bottom, top


t = np.arange(1, steps + 1) * env.dt
fig, axes = plt.subplots(4, 2, figsize=(12, 10), sharex=True)
for col, (name, (policy, _)) in enumerate(policies.items()):
    qpos, qvel, act, tension, done = jax.device_get(trace(policy))
    alive = ~done
    leg_tilt = np.degrees([env.angles(q, np)[0] for q in qpos])
    touch, bottom, top = phases(qvel, foot_gap(qpos))
    axes[0, col].plot(t, qpos[:, env.leg_qadr + 2], label="leg centre height (m)")
    axes[1, col].plot(t, np.where(alive, leg_tilt, np.nan))
    axes[2, col].plot(t, tension)
    axes[3, col].plot(t, act * 100)
    for ax in axes[:, col]:
        for x in (touch, bottom, top):
            ax.axvline(t[x], color="k", lw=0.6, ls=":")
        ax.grid(alpha=0.3)
    times = f"touchdown {t[touch]:.3f} s, deepest {t[bottom]:.3f} s, rebound top {t[top]:.3f} s"
    axes[0, col].set_title(f"{name}: {times} (dotted)")
axes[0, 0].set_ylabel("leg centre height (m)")
axes[1, 0].set_ylabel("leg tilt (deg)")
axes[2, 0].set_ylabel("cable tension (N)")
axes[3, 0].set_ylabel("rest length (cm)")
axes[3, 0].set_xlabel("time (s)")
axes[3, 1].set_xlabel("time (s)")
fig.tight_layout()
""",
    ),
    (
        "md",
        "## Robustness curves\n\n`EPISODES` seeded episodes per condition, the same seeds for both policies "
        "(`experiments/robustness.py` runs the full table with 100, on both engines).",
    ),
    (
        "code",
        """\
evaluator = ev.build_evaluator(dataclasses.replace(params, horizon_steps=HORIZON_STEPS))
pushes, _, _ = ev.push_conditions(params.drop_height, ev.PUSH_IMPULSES_N_S, EPISODES, 0, env.dt)
sweeps = {
    "drop height (m)": (
        ev.HEIGHTS_M,
        Conditions.grid(params.drop_height, len(ev.HEIGHTS_M), drop_height=ev.HEIGHTS_M),
    ),
    "control rate (Hz), held": (
        [params.control_frequency_hz / k for k in ev.HOLDS],
        Conditions.grid(params.drop_height, len(ev.HOLDS), hold=ev.HOLDS),
    ),
    "push (N s)": (ev.PUSH_IMPULSES_N_S, pushes),
}
fig, axes = plt.subplots(1, len(sweeps), figsize=(15, 4))
for ax, (label, (values, conditions)) in zip(axes, sweeps.items(), strict=True):
    for name, (policy, _) in policies.items():
        lengths = evaluator.lengths_s(policy, "policy", conditions, EPISODES, seed=1)
        ax.plot(values, ev.reached(lengths, evaluator.horizon_s).mean(1), "o-", label=name)
    ax.set_xlabel(label)
    ax.set_ylabel(f"stand {evaluator.horizon_s:g} s")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend()
axes[1].invert_xaxis()
fig.tight_layout()
""",
    ),
]


HOPPING = [
    (
        "md",
        "# Hopping\n\nThe hop task on the standing task's physics: how high any rest-length schedule lifts "
        "the robot and lands it standing (the limit study), one hop of the shipped hop policy phase by "
        "phase, and the policy's 10-hop sequences against their commands (`docs/hopping.md` has the "
        "full tables).",
    ),
    ("code", SETUP),
    (
        "code",
        """\
import dataclasses
import json
import tempfile
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

from hopper_mjx import native
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import from_dict
from hopper_mjx.env import HopperEnv
from hopper_mjx.evaluate.hopping import HOP_HORIZON_STEPS, HOP_LIMIT_M, hop_experiment, hop_phases
from hopper_mjx.policy import load_policy

root = Path.cwd() if (Path.cwd() / "policies").exists() else Path.cwd().parent
policy, raw = load_policy(root / "policies" / "hop.npz")
env = HopperEnv(from_dict(raw).env)
""",
    ),
    ("code", "# SMALL\nSECONDS = 4.0\nEPISODES = 10"),
    (
        "md",
        "## The limit\n\n`experiments/hop_limit.py` searches 1 s schedules of two symmetric channels (bottom "
        "cables, top cables) by the cross-entropy method on batched MJX rollouts, from the robust "
        "policy's stance, and replays the best natively in float64. Its results file and figure, then "
        "the longest single hop toward an edge (0 deg) and a corner (45 deg), searched with the same "
        "two channels tilted toward the direction as well:",
    ),
    (
        "code",
        """\
study = json.loads((root / "docs" / "results" / "hop_limit.json").read_text())
for row in study["rows"]:
    print(dict(zip(study["columns"][:6], row[:6], strict=True)))
print(f"the evaluation's heights are fractions of {HOP_LIMIT_M * 1e3:.1f} mm")
display(Image(filename=str(root / "docs" / "results" / "hop_limit.png"), width=520))
for direction in ("0deg", "45deg"):
    far = json.loads((root / "docs" / "results" / f"hop_limit_distance_{direction}.json").read_text())
    for row in far["rows"]:
        print(direction, dict(zip(far["columns"][:5], row[:5], strict=True)))
""",
    ),
    (
        "md",
        "## One hop, phase by phase\n\nA seeded drop with every command held at half the limit, in "
        "place, on native MuJoCo, every control step. The hop shown is the sixth flight after the drop "
        "landed: the crouch (the frame lowest on its leg), the thrust, the take-off, the apex and the "
        "touchdown (dotted). Tensions are the cables' pull; rest lengths are the motors' positions, "
        "the means of the four bottom cables (from the foot) and of the four top ones.",
    ),
    (
        "code",
        """\
command = np.array([[0.5 * HOP_LIMIT_M, 0.0, 0.0]], np.float32)
rows = Conditions.nominal(env.params.drop_height, 1, np).replace(command=command)
rng = jax.random.split(jax.random.PRNGKey(0), 1)
qpos, qvel = native.NativeEvaluator(env, workers=1).starts(rng, rows)
episode = native.Episodes(env, [native.EpisodeSpec(qpos[0], qvel[0], "agent", rows.row(0))], 10**9)
decide, data = native.NativePolicy.of(policy), episode.batch.datas[0]
record = {"gap": [], "frame_z": [], "rest": [], "tension": []}
for _ in range(round(SECONDS / (env.dt * env.action_repeat))):
    deciding = episode.deciding()
    if deciding.size:
        episode.decide(deciding, decide(episode.sensed(deciding)))
    episode.sense(episode.advance())
    record["gap"].append(env.clearance(data.qpos, np))
    record["frame_z"].append(data.qpos[env.frame_qadr + 2])
    record["rest"].append(data.act.copy())
    record["tension"].append(-data.actuator_force.copy())
record = {k: np.array(v) for k, v in record.items()}
t = np.arange(1, len(record["gap"]) + 1) * env.dt * env.action_repeat
phases = hop_phases(record["gap"], record["frame_z"], env.params.task.flight_clearance_m, 5)
bottom, top = env.bottom_and_top_cables().astype(bool)
window = slice(phases["crouch"] - 150, phases["touchdown"] + 150)
fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
axes[0].plot(t[window], 1e3 * record["gap"][window], label="foot clearance")
frame_rise = record["frame_z"][window] - record["frame_z"][window].min()
axes[0].plot(t[window], 1e3 * frame_rise, label="frame height, from its lowest")
for name, mask in (("bottom cables", bottom), ("top cables", top)):
    axes[1].plot(t[window], record["tension"][window][:, mask].mean(1), label=name)
    axes[2].plot(t[window], 1e3 * record["rest"][window][:, mask].mean(1), label=name)
for ax in axes:
    for i in phases.values():
        ax.axvline(t[i], color="k", ls=":", lw=0.8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
for name, i in phases.items():
    axes[0].text(t[i], axes[0].get_ylim()[1], name, rotation=90, va="top", fontsize=8)
axes[0].set_ylabel("mm")
axes[1].set_ylabel("tension, mean (N)")
axes[2].set_ylabel("rest length, mean (mm)")
axes[2].set_xlabel("time since the drop (s)")
fig.tight_layout()
""",
    ),
    (
        "md",
        "## The evaluation\n\n`EPISODES` seeded sequences per cell on native MuJoCo: five heights in "
        "place, eight directions at two distances, and the zero command (`hopper-mjx evaluate "
        "--experiment hop` runs 100 a cell on either engine and writes the same files).",
    ),
    (
        "code",
        """\
out = Path(tempfile.mkdtemp())
sequences = HopperEnv(dataclasses.replace(env.params, horizon_steps=HOP_HORIZON_STEPS))  # 20 s to stand
table = hop_experiment(native.NativeEvaluator(sequences), policy, out, episodes=EPISODES, seed=1, media=False)
for row in table:
    print(row)
display(Image(filename=str(out / "hop.png")))
""",
    ),
]


def write(name: str, cells: list[tuple[str, str]]) -> None:
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_markdown_cell(src) if kind == "md" else nbformat.v4.new_code_cell(src.rstrip("\n"))
        for kind, src in cells
    ]
    for i, cell in enumerate(nb.cells):
        cell.id = (
            f"cell-{i}"  # the same ids every time, so a regenerated notebook diffs only where it changed
        )
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, HERE / name)


def publish(name: str) -> None:
    """Run notebook `name` as written (full settings) from notebooks/, and keep the executed copy."""
    from nbclient import NotebookClient

    nb = nbformat.read(HERE / name, as_version=4)
    NotebookClient(
        nb, timeout=3600, kernel_name="python3", resources={"metadata": {"path": str(HERE)}}
    ).execute()
    for cell in nb.cells:  # XLA's own log lines (a slow-compile alarm) are not the notebook's output
        if "outputs" in cell:
            cell.outputs = [o for o in cell.outputs if o.get("name") != "stderr"]
    PUBLISHED.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, PUBLISHED / name)
    print(f"wrote {PUBLISHED / name}")


NOTEBOOKS = {
    "01_model.ipynb": MODEL,
    "02_train_and_evaluate.ipynb": TRAIN,
    "03_robustness.ipynb": ROBUST,
    "04_hopping.ipynb": HOPPING,
}

if __name__ == "__main__":
    for name, cells in NOTEBOOKS.items():
        write(name, cells)
    if "--execute" in sys.argv[1:]:
        for name in [a for a in sys.argv[1:] if a in NOTEBOOKS] or NOTEBOOKS:
            publish(name)
