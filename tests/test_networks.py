"""The orthogonal initialiser: orthonormal, Haar-like, and free of LAPACK calls (which wedged XLA's CPU pool)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from discount_jax import networks


@pytest.mark.parametrize("shape", [(18, 64), (64, 64), (64, 6), (245, 64)])
def test_orthogonal_kernels_have_orthonormal_rows_or_columns(shape):
    w = np.asarray(networks.orthogonal(2.0)(jax.random.PRNGKey(0), shape))
    assert w.shape == shape
    gram = w.T @ w if shape[0] >= shape[1] else w @ w.T
    np.testing.assert_allclose(gram, 4.0 * np.eye(min(shape)), atol=1e-5)


def test_orthogonal_matches_the_sign_corrected_qr_of_the_same_gaussian():
    key, (m, k) = jax.random.PRNGKey(3), (32, 8)
    q_ref, r = np.linalg.qr(np.asarray(jax.random.normal(key, (m, k)), np.float64))
    q_ref = q_ref * np.sign(np.diag(r))  # R with a positive diagonal: the Haar-distributed factor
    np.testing.assert_allclose(networks.orthogonal()(key, (m, k)), q_ref, atol=1e-5)
    np.testing.assert_allclose(networks.orthogonal()(key, (k, m)), q_ref.T, atol=1e-5)


def test_vmapped_network_init_calls_no_linear_algebra_library():
    actor = networks.Actor(3)
    init = jax.vmap(lambda key: actor.init(key, jnp.zeros((5,))))
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    program = jax.jit(init).lower(keys).as_text()
    assert "custom_call" not in program and "lapack" not in program
    # ...whereas flax's own orthogonal initialiser is a (batched) LAPACK QR on the CPU.
    flax_init = jax.vmap(lambda key: jax.nn.initializers.orthogonal()(key, (8, 8)))
    assert "lapack" in jax.jit(flax_init).lower(keys).as_text()
    with pytest.raises(ValueError, match="2-D kernels"):
        networks.orthogonal()(jax.random.PRNGKey(0), (2, 3, 4))
