"""First-order calibration: an optax optimiser on the scalar loss, keeping the best point.

The options besides Gauss-Newton (`"adam"`, `"lbfgs"` with its zoom line search, or any
optax `GradientTransformation`) run this loop: a step whose loss is not finite or reaches
the failure `penalty` is refused (Adam halves its rate and restarts from the best point; any
other optimiser stops there); the loop stops converged when the loss falls below `tol`, and
not converged after `patience` steps without a relative gain of 1e-3 or at `max_iter`.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import numpy as np

# No `import optax` here but in the functions: its import is 0.1-0.2 s of every CLI call.

__all__ = ["FirstOrderRun", "first_order", "make_optimizer"]


@dataclasses.dataclass
class FirstOrderRun:
    """Where [`first_order`][feh_jax._first_order.first_order] stopped: the best `theta`
    and its loss `best`, the accepted losses `history`, `iterations`, the stop `message`,
    and whether it `converged`."""

    theta: object
    best: float
    history: list
    iterations: int
    message: str
    converged: bool


def make_optimizer(optimizer, learning_rate):
    """`(transformation, is_lbfgs)` for `optimizer` (a name or an optax transformation)."""
    import optax

    if isinstance(optimizer, optax.GradientTransformation):
        return optimizer, False
    if optimizer == "adam":
        return optax.adam(learning_rate), False
    if optimizer == "lbfgs":
        return optax.lbfgs(), True
    raise ValueError(
        f"optimizer must be 'gauss-newton', 'adam', 'lbfgs' or an optax transformation, "
        f"got {optimizer!r}"
    )


def first_order(
    problem,
    theta,
    loss0,
    loss_fn,
    optimizer,
    learning_rate,
    *,
    max_iter,
    tol,
    patience,
    penalty,
    bar,
) -> FirstOrderRun:
    """Run the first-order loop (module docstring) on `problem.loss(theta)` from `theta`
    (loss `loss0`); `loss_fn(problem, theta)` is the host-side loss of a step and `bar` a
    progress bar. **Returns:** a [`FirstOrderRun`][feh_jax._first_order.FirstOrderRun]."""
    import optax

    opt, is_lbfgs = make_optimizer(optimizer, learning_rate)

    @eqx.filter_jit
    def step(prob, opt, theta, state):
        if is_lbfgs:
            value, grad = optax.value_and_grad_from_state(prob.loss)(theta, state=state)
            updates, state = opt.update(
                grad, state, theta, value=value, grad=grad, value_fn=prob.loss
            )
        else:
            value, grad = jax.value_and_grad(prob.loss)(theta)
            updates, state = opt.update(grad, state, theta)
        return optax.apply_updates(theta, updates), state

    state = opt.init(theta)
    history = [loss0]
    best, best_theta, stall = loss0, theta, 0
    converged, message = False, "max_iter reached"
    k = 0
    for k in range(1, max_iter + 1):
        new_theta, new_state = step(problem, opt, theta, state)
        value = float(loss_fn(problem, new_theta))
        if not np.isfinite(value) or value >= penalty:
            message = "a step failed (solver or non-finite loss); kept the best point"
            if optimizer != "adam":  # a user's transformation is never swapped for Adam
                break
            learning_rate *= 0.5
            opt, _ = make_optimizer("adam", learning_rate)
            state, theta = opt.init(best_theta), best_theta
            continue
        theta, state = new_theta, new_state
        history.append(value)
        bar.update(k, loss=value)
        stall = 0 if value < best * (1 - 1e-3) else stall + 1
        if value < best:
            best, best_theta = value, theta
        if value < tol:
            converged, message = True, f"loss below tol = {tol:g}"
            break
        if stall >= patience:
            # A stall is not a met criterion (first-order steps stall short of a minimum).
            message = f"not converged: no relative improvement above 1e-3 for {patience} steps"
            break
    return FirstOrderRun(best_theta, best, history, k, message, converged)
