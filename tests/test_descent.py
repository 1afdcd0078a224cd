"""planning.descent: projected Adam against a NumPy transcription of Adam."""

import jax
import jax.numpy as jnp
import numpy as np

from vrrt_jax.planning import descent


def numpy_projected_adam(grad_fn, loss_fn, q0, lower, upper, lr, steps, b1=0.9, b2=0.999, eps=1e-8):
    """Every iterate and its loss, Kingma & Ba's Adam with bias correction, then clipping."""
    q = np.array(q0, np.float64)
    m = np.zeros_like(q)
    v = np.zeros_like(q)
    qs, losses = [q.copy()], [loss_fn(q)]
    for t in range(1, steps + 1):
        g = grad_fn(q)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        q = np.clip(q - lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps), lower, upper)
        qs.append(q.copy())
        losses.append(loss_fn(q))
    return np.stack(qs), np.asarray(losses)


def test_descend_matches_numpy_adam_with_projection_and_keeps_the_best_iterate():
    # A tilted bowl whose minimum lies outside the box in one coordinate: the
    # projection binds there, and a large step makes the loss go up and down.
    centre = np.array([0.6, -2.0, 0.1])
    scale = np.array([1.0, 3.0, 0.5])
    lower, upper = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    loss_np = lambda q: float(np.sum(scale * (q - centre) ** 2))  # noqa: E731
    grad_np = lambda q: 2 * scale * (q - centre)  # noqa: E731

    def value_and_grad(q):
        return jax.value_and_grad(lambda x: jnp.sum(scale * (x - centre) ** 2))(q)

    q0 = np.array([-0.5, 0.5, 0.9])
    lr, steps = 0.3, 40
    run = jax.jit(lambda q: descent.descend(value_and_grad, descent.adam(lr), q, lower, upper, steps))(
        jnp.asarray(q0, jnp.float32))
    qs, losses = numpy_projected_adam(grad_np, loss_np, q0, lower, upper, lr, steps)
    np.testing.assert_allclose(np.asarray(run.losses), losses, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(run.q), qs[-1], atol=1e-4)
    assert float(run.loss0) == np.float32(run.losses[0]) and abs(float(run.loss) - losses[-1]) < 1e-4
    best = int(np.argmin(losses))
    np.testing.assert_allclose(np.asarray(run.best_q), qs[best], atol=1e-4)
    assert float(run.best_loss) == float(np.min(np.asarray(run.losses)))
    assert np.asarray(run.q)[1] == lower[1]  # the projection held
    assert not np.all(np.diff(losses) <= 0)  # the step overshoots: the best is not simply the last


def test_descend_reports_the_start_when_no_loss_is_finite():
    def value_and_grad(q):
        return jnp.float32(jnp.nan), jnp.zeros_like(q)

    q0 = jnp.array([0.2, -0.1])
    run = descent.descend(value_and_grad, descent.adam(0.1), q0, -jnp.ones(2), jnp.ones(2), 5)
    np.testing.assert_array_equal(np.asarray(run.best_q), np.asarray(q0))
    assert np.isnan(float(run.best_loss)) and np.isnan(float(run.loss0))


def test_an_early_stop_ends_where_the_stall_rule_replayed_on_the_full_descent_fires():
    # A bowl whose loss flattens: the relative rule (``stopping.replay``) fires long before the last step.
    from vrrt_jax.planning.stopping import replay

    def value_and_grad(q):
        return jax.value_and_grad(lambda x: 1.0 + jnp.sum(jnp.square(x - 0.3)))(q)

    q0, lower, upper = jnp.asarray([-0.5, 0.8], jnp.float32), -jnp.ones(2), jnp.ones(2)
    run = jax.jit(lambda q, tol: descent.descend(value_and_grad, descent.adam(0.05), q, lower, upper, 200, tol, 10))
    full, early = run(q0, -1.0), run(q0, 1e-3)
    assert int(full.evaluations) == 201 and np.all(np.isfinite(np.asarray(full.losses)))
    stop = replay(np.minimum.accumulate(np.asarray(full.losses, np.float64)), 1e-3, 10)
    assert stop is not None and stop < 100
    assert int(early.evaluations) == stop + 1
    np.testing.assert_array_equal(np.asarray(early.losses)[:stop + 1], np.asarray(full.losses)[:stop + 1])
    assert np.all(np.isnan(np.asarray(early.losses)[stop + 1:]))
    best = int(np.argmin(np.asarray(full.losses)[:stop + 1]))
    assert float(early.best_loss) == float(full.losses[best]) and float(early.loss) == float(full.losses[stop])
    assert float(early.best_loss) >= float(full.best_loss)
