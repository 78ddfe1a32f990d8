"""A tour of rlqr from Python, with the client (`rlqr_client`): demonstrations of a double
integrator made here with NumPy, a fit, its gain, the controller as a MATLAB file, and how the
gain does on the true system.

Start a service first (`rlqr serve --with-worker`), then run `python examples/tour.py` in the
directory where the service wrote `rlqr-default.key`, or open this file as a notebook (its
`# %%` cells). The client finds the service in `RLQR_URL` (default http://127.0.0.1:8000) and
the key in `RLQR_KEY`, `RLQR_KEY_FILE`, `~/.config/rlqr/key` or `./rlqr-default.key`.
"""

# %% Connect
import numpy as np
import scipy.io
import scipy.linalg

from rlqr_client import Client, FitFailed

client = Client()
print(f"connected to {client.url}")

# %% Demonstrations: an LQR expert on the double integrator (position, velocity; force)
dt = 0.1
A = np.array([[1.0, dt], [0.0, 1.0]])
B = np.array([[0.5 * dt**2], [dt]])
Q, R = np.eye(2), np.eye(1)
P = scipy.linalg.solve_discrete_are(A, B, Q, R)
K_expert = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)  # u = K x

rng = np.random.default_rng(0)
states, actions = [], []
for _ in range(16):
    x = rng.normal(size=2)
    xs, us = [x], []
    for _ in range(20):
        u = K_expert @ x + 0.05 * rng.normal(size=1)  # a slightly noisy expert
        x = A @ x + B @ u + 0.01 * rng.normal(size=2)
        xs.append(x)
        us.append(u)
    states.append(np.array(xs))  # (T + 1, n)
    actions.append(np.array(us))  # (T, m)

dataset = client.create_dataset("double integrator (tour)", zip(states, actions, strict=True))
count, n, m = dataset["trajectory_count"], dataset["n"], dataset["m"]
print(f"dataset {dataset['id']}: {count} trajectories, n = {n} states, m = {m} action(s)")

# %% A fit: the nominal LQR layer, learning the model A_bar, B_bar from the demonstrations
fit = client.submit(
    dataset["id"],
    name="tour: double integrator",
    tags=["tour"],
    layer="dare",
    learn=["A_bar", "B_bar"],
    iterations=30,
)
print(f"fit {fit['id']} {fit['state']}")
try:
    fit = client.wait(fit["id"])  # a progress bar; NoWorkerWarning if no worker takes it
except FitFailed as failure:
    raise SystemExit(f"the fit failed: {failure.error}") from None

# %% The learned gain, beside the expert's
controller = client.controller(fit["id"])
K = np.array(controller["K"])
print("learned K =", np.array2string(K, precision=4))
print("expert's K =", np.array2string(K_expert, precision=4))
print(f"|K - K*| / |K*| = {np.linalg.norm(K - K_expert) / np.linalg.norm(K_expert):.3f}")
for warning in controller["warnings"]:
    print("warning:", warning)

# %% The controller as a MATLAB file (also .npz or .json)
path = client.export_controller(fit["id"], "tour-controller.mat")
print(f"wrote {path}: {sorted(k for k in scipy.io.loadmat(path) if not k.startswith('__'))}")

# %% How the gain does on the true system, and on the fit's own model and set
on_truth = client.evaluate(K, A=A, B=B, Q=Q, R=R, sigma=0.01)
print(
    f"on the true system: spectral radius {on_truth['spectral_radius']:.4f},"
    f" stationary cost {on_truth['stationary_cost']:.4g}"
)
on_fit = client.evaluate(fit_id=fit["id"])
print(f"on the learned model: spectral radius {on_fit['spectral_radius']:.4f}, stable {on_fit['stable']}")
print(f"{len(client.list_evaluations(fit['id']))} evaluation(s) stored for the fit")
client.close()
