"""Neural pieces shared by NSAC (its critic, its warm start) and the neural baselines: the flax
MLP, minibatch fitting with optax, the squared value loss, advantage normalisation, the MLP
softmax policy and its loss, and one A2C actor step as a struct-in, struct-out function."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from nsac_jax.core.rules import entropy, masked_logits
from nsac_jax.learning.normalize import identity
from nsac_jax.learning.rollout import EnvRunner, Transition, collect

INITS = ("orthogonal", "lecun_normal")


class MLP(nn.Module):
    """MLP (tanh, or ``activation="relu"``): [N, d] -> [N, out] (out = 1 gives a value head
    squeezed to [N]); ``weight_init`` "orthogonal": orthogonal weights, gain sqrt(2) in the hidden
    layers and 1 for a value head or 0.01 for logits; "lecun_normal": flax's ``Dense`` default
    everywhere. Biases start at 0."""

    hidden: Sequence[int]
    out: int = 1
    activation: str = "tanh"
    weight_init: str = "orthogonal"

    def _kernel_init(self, gain: float):
        if self.weight_init not in INITS:
            raise ValueError(f"weight_init: expected one of {', '.join(INITS)}, got {self.weight_init!r}")
        return nn.initializers.orthogonal(gain) if self.weight_init == "orthogonal" else nn.initializers.lecun_normal()

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.Dense(h, kernel_init=self._kernel_init(jnp.sqrt(2.0)))(x)
            x = nn.relu(x) if self.activation == "relu" else nn.tanh(x)
        scale = 1.0 if self.out == 1 else 0.01
        y = nn.Dense(self.out, kernel_init=self._kernel_init(scale))(x)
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


def normalize_advantages(adv: jax.Array) -> jax.Array:
    """Advantages of any shape shifted to mean 0 and scaled to std 1 (``+ 1e-8``), as SB3 does."""
    return (adv - adv.mean()) / (adv.std() + 1e-8)


def mlp_policy(actor: MLP, params, inputs: Callable[[jax.Array], jax.Array] = identity):
    """``act(key, obs [E, d], mask [E, A]) -> (actions [E], log_probs [E, A])`` of the softmax of
    ``actor`` applied to ``inputs(obs)`` (e.g. normalised observations), illegal logits at -inf."""

    def act(key, obs, mask):
        logits = masked_logits(actor.apply(params, inputs(obs)), mask)
        return jax.random.categorical(key, logits).astype(jnp.int32), jax.nn.log_softmax(logits)

    return act


def policy_loss(actor: MLP, params, obs, actions, adv, entropy_coef: float, mask=None):
    """``-mean(A log pi(a|s)) - entropy_coef * mean H(pi(.|s))`` over any leading shape, the
    policy masked to the legal actions ``mask [..., A]`` (None: all legal)."""
    logp = jax.nn.log_softmax(masked_logits(actor.apply(params, obs), mask))
    chosen = jnp.take_along_axis(logp, actions[..., None], axis=-1)[..., 0]
    return -jnp.mean(adv * chosen) - entropy_coef * jnp.mean(entropy(logp, mask))


@struct.dataclass
class ActorState:
    """An MLP actor's parameters and its optimizer state."""

    params: Any
    opt_state: Any


@struct.dataclass
class A2COutcome:
    """What one :meth:`A2CStep.__call__` returns: the advanced envs, the updated actor, the
    rollout ([S, E] leaves) and whatever the critic step returned besides advantages."""

    runner: EnvRunner
    actor: ActorState
    traj: Transition
    critic_aux: Any


@dataclasses.dataclass(frozen=True)
class A2CStep:
    """One A2C actor update with a pluggable critic, shared by the A2C baseline and NSAC's neural
    warm start. Static pieces: the env, the MLP ``actor`` and its ``optimizer``, ``num_steps``
    per env, ``entropy_coef``, and ``inputs`` (what the actor sees of an observation)."""

    env: Any
    env_params: Any
    actor: MLP
    optimizer: optax.GradientTransformation
    num_steps: int
    entropy_coef: float
    inputs: Callable[[jax.Array], jax.Array] = identity

    def __call__(self, rollout_key, critic_key, runner: EnvRunner, actor: ActorState,
                 critic_step: Callable[[jax.Array, Transition], tuple[jax.Array, Any]]) -> A2COutcome:
        """Collect ``num_steps`` steps with the actor; ``critic_step(key, traj) -> (advantages
        [S, E], aux)`` (which also trains the critic); one optimizer step of the actor."""
        act = mlp_policy(self.actor, actor.params, self.inputs)
        runner, traj = collect(rollout_key, self.env, self.env_params, runner, act, self.num_steps)
        adv, aux = critic_step(critic_key, traj)
        obs = self.inputs(traj.obs)
        grads = jax.grad(lambda p: policy_loss(self.actor, p, obs, traj.action, adv, self.entropy_coef, traj.mask))(actor.params)
        updates, opt_state = self.optimizer.update(grads, actor.opt_state, actor.params)
        return A2COutcome(runner, ActorState(optax.apply_updates(actor.params, updates), opt_state), traj, aux)
