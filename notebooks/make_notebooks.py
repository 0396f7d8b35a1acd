"""Writes the notebooks from the cells below, without outputs, so they are reviewed (and linted) as code.

    python notebooks/make_notebooks.py

Each notebook has one cell starting `# SMALL`: the test suite swaps it for smaller settings.
"""

from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent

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
import jax.numpy as jnp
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
cfg = dataclasses.replace(quick, iterations=ITERATIONS, eval_every=5)
run = Path(tempfile.mkdtemp()) / "quick"
rows = train(cfg, run)
plt.plot([r["episodes"] for r in rows], [r["mean_length_s"] for r in rows])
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
learned = np.asarray(evaluate(policy, key, conditions)) * env.dt
zero = np.asarray(evaluate(LinearPolicy.zero(), key, conditions)) * env.dt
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


def write(name: str, cells: list[tuple[str, str]]) -> None:
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_markdown_cell(src) if kind == "md" else nbformat.v4.new_code_cell(src.rstrip("\n"))
        for kind, src in cells
    ]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, HERE / name)


if __name__ == "__main__":
    write("01_model.ipynb", MODEL)
    write("02_train_and_evaluate.ipynb", TRAIN)
