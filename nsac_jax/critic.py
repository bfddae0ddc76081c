"""The neural critic ``V_phi(s)``: a flax MLP trained with optax on squared value targets."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax


class MLP(nn.Module):
    """MLP (tanh, or ``activation="relu"``): [N, d] -> [N, out] (out = 1 gives a value head
    squeezed to [N]); orthogonal init, output gain 1 for a value head and 0.01 for logits."""

    hidden: Sequence[int]
    out: int = 1
    activation: str = "tanh"

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.Dense(h, kernel_init=nn.initializers.orthogonal(jnp.sqrt(2.0)))(x)
            x = nn.relu(x) if self.activation == "relu" else nn.tanh(x)
        scale = 1.0 if self.out == 1 else 0.01
        y = nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(scale))(x)
        return y[..., 0] if self.out == 1 else y


def fit_minibatches(key, params, opt_state, optimizer, loss_fn, data, epochs: int, minibatches: int):
    """``epochs`` shuffled passes of ``minibatches`` Adam steps of ``loss_fn(params, batch)`` over
    ``data`` (pytree, leading axis n). -> (params, opt_state, mean loss)."""
    n = jax.tree.leaves(data)[0].shape[0]
    size = n // minibatches

    def epoch(carry, epoch_key):
        params, opt_state = carry
        perm = jax.random.permutation(epoch_key, n)[: size * minibatches].reshape(minibatches, size)

        def step(carry, idx):
            params, opt_state = carry
            batch = jax.tree.map(lambda leaf: leaf[idx], data)
            loss, grads = jax.value_and_grad(loss_fn)(params, batch)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), perm)
        return (params, opt_state), losses.mean()

    (params, opt_state), losses = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, epochs))
    return params, opt_state, losses.mean()


def value_loss(network: MLP):
    """Squared error of ``network`` against targets: loss(params, (obs [n, d], target [n]))."""

    def loss(params, batch):
        obs, target = batch
        return jnp.mean((network.apply(params, obs) - target) ** 2)

    return loss
