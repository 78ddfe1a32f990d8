"""Gradients against central finite differences, norm-wise, for layers that take batches.

For an input direction V, compare the Jacobian-vector product J V of each output (autograd:
one reverse pass per output entry) with the 5-point central difference
(8 (f(x+hV) - f(x-hV)) - (f(x+2hV) - f(x-2hV))) / 12h, whose truncation error is O(h^4).
All perturbed problems go to the layer in one batched call. The error is
|J V - FD| / |FD| over the output's entries (so a random weighting cannot cancel the signal).
"""

import torch

ERRORS: list[tuple[str, float]] = []


def directional_errors(fn, inputs: dict, directions: dict, h: float, reference_fn=None) -> dict:
    """{(input, output): relative error}; fn(**inputs) -> {output name: tensor}.

    The finite differences use `reference_fn` (default: fn itself), so that the gradients of a
    less accurate configuration can be judged against an accurate forward solution.
    """
    reference_fn = reference_fn or fn
    leaves = {k: v.detach().clone().requires_grad_(True) for k, v in inputs.items()}
    outputs = fn(**leaves)
    ad = {}
    for out_name, out in outputs.items():
        flat = out.reshape(-1)
        rows = []
        for entry in flat:
            grads = torch.autograd.grad(entry, list(leaves.values()), retain_graph=True, allow_unused=True)
            rows.append({k: g for k, g in zip(leaves, grads, strict=True)})
        for in_name in directions:
            jv = torch.stack(
                [
                    (row[in_name] * directions[in_name]).sum()
                    if row[in_name] is not None
                    else torch.zeros((), dtype=flat.dtype)
                    for row in rows
                ]
            )
            ad[in_name, out_name] = jv

    steps = torch.tensor([2.0, 1.0, -1.0, -2.0], dtype=torch.float64) * h
    names = list(directions)
    batched = {}
    for k, v in inputs.items():
        copies = []
        for in_name in names:
            for step in steps:
                copies.append(v + step * directions[k] if k == in_name else v)
        batched[k] = torch.stack(copies)
    with torch.no_grad():
        perturbed = reference_fn(**batched)
    errors = {}
    for out_name, out in perturbed.items():
        out = out.reshape(len(names), 4, -1)
        for i, in_name in enumerate(names):
            f2, f1, m1, m2 = out[i]
            fd = (8 * (f1 - m1) - (f2 - m2)) / (12 * h)
            jv = ad[in_name, out_name]
            scale = fd.norm()
            # Where the derivative is zero (dK/dsigma), compare absolutely.
            errors[in_name, out_name] = float((jv - fd).norm() / (scale if scale > 1e-9 else 1.0))
    return errors


def assert_gradients_match(label: str, fn, inputs: dict, directions: dict, h: float, tolerance: float):
    errors = directional_errors(fn, inputs, directions, h)
    for (in_name, out_name), error in errors.items():
        ERRORS.append((f"{label}: d{out_name}/d{in_name}", error))
    bad = {key: f"{error:.1e}" for key, error in errors.items() if not error <= tolerance}
    assert not bad, f"{label}: gradient errors above {tolerance}: {bad}"
    return errors
