"""Any finite MDP as an environment, and the conventions shared by tabular environments.

Tabular environments have integer states ``0 .. S - 1`` (the indices of their ``to_mdp``),
Discrete actions ``0 .. A - 1`` and a state pytree :class:`TabularState`; most are observed
by the state index, and start and step through :func:`tabular_start` and
:func:`tabular_outcome`.

Invalid actions (the rule every tabular and classic-control env in jaxmdp follows, through
:func:`valid_action` and :func:`unless_invalid`): an action outside
``[0, A)`` (or a non-integer one), or an action masked in the current state, is NOT executed:
the state stays the same, the reward is 0, ``terminated`` is False, the step still counts
toward the time limit, and ``info["invalid_action"]`` is True (False on valid steps). It is
never clipped to a neighbouring action. ``to_mdp`` gives masked (state, action) pairs the same
stay-put, reward-0 row, so the model and ``step`` agree on them too (and ``action_mask`` marks
them unavailable for the solvers).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxmdp.mdp import MDP, float_dtype, is_concrete

from .core import Discrete, Env, EnvParams, pytree_dataclass, tree_select


@pytree_dataclass
class TabularState:
    """Attributes:
    state: [] int32 state index.
    time: [] int32 steps taken in this episode.
    """

    state: Any
    time: Any = 0


def valid_action(action: jax.Array, num_actions: int, mask_row: jax.Array | None = None):
    """(valid [] bool, safe_action [] int32): ``safe_action`` is an in-range index to gather
    with (its result must be discarded when not ``valid``). ``mask_row [A]`` bool optional."""
    action = jnp.asarray(action)
    in_range = (action >= 0) & (action < num_actions)
    if jnp.issubdtype(action.dtype, jnp.floating):
        in_range = in_range & (jnp.floor(action) == action)
    safe = jnp.where(in_range, action, 0).astype(jnp.int32)
    valid = in_range if mask_row is None else in_range & mask_row[safe]
    return valid, safe


def unless_invalid(valid: jax.Array, state: Any, reached: Any, reward: Any):
    """The invalid-action rule: an invalid action is a no-op with reward 0.

    ``state`` and ``reached`` (what the executed action reaches) are two pytrees of one
    structure: a tabular env's [] state index, a classic-control env's state record.
    Returns (next_state: ``reached`` where ``valid``, else ``state``; reward [] float, 0 when
    not ``valid``; info with ``info["invalid_action"]``)."""
    next_state = tree_select(valid, reached, state)
    reward = jnp.where(valid, reward, 0.0).astype(float_dtype())
    return next_state, reward, {"invalid_action": ~valid}


def tabular_start(state: Any) -> tuple[jax.Array, TabularState]:
    """``reset_env``'s (obs, state) of a tabular env observed by its state index, at the
    state index ``state`` [] int."""
    state = jnp.asarray(state, jnp.int32)
    return state, TabularState(state=state, time=jnp.zeros((), jnp.int32))


def tabular_outcome(
    valid: jax.Array,
    state: TabularState,
    reached: jax.Array,
    reward: jax.Array,
    terminal: jax.Array | None = None,
):
    """``step_env``'s (obs, state, reward, terminated, info) of a tabular env observed by its
    state index, from the executed action's ``reached`` [] state index and ``reward`` []:
    the invalid-action rule (:func:`unless_invalid`) applied; terminated when a valid action
    reaches a state marked in ``terminal`` [S] bool (None: the env has no terminal states)."""
    next_state, reward, info = unless_invalid(valid, state.state, reached, reward)
    next_state = next_state.astype(jnp.int32)
    terminated = jnp.array(False) if terminal is None else valid & terminal[next_state]
    return next_state, state.replace(state=next_state), reward, terminated, info


@pytree_dataclass
class FromMDPParams(EnvParams):
    """Attributes:
    mdp: the :class:`jaxmdp.MDP` (a leaf group, so a batch of MDPs can be vmapped).
    max_steps_in_episode: the time limit.
    """

    mdp: Any = None


NO_TIME_LIMIT = 2**31 - 1  # max_steps_in_episode=None: an int32 limit never reached in practice


def time_limit(max_steps_in_episode: int | None) -> int:
    """The default time limit a model env stores for its ``max_steps_in_episode`` argument:
    the number itself, or :data:`NO_TIME_LIMIT` for None (no limit, a continuing task)."""
    return NO_TIME_LIMIT if max_steps_in_episode is None else max_steps_in_episode


class FromMDP(Env):
    """An environment that samples a :class:`jaxmdp.MDP`.

    - reset: s_0 ~ ``mdp.initial``;
    - step: s' ~ P(. | s, a), reward R(s, a) (the expected reward: the MDP has no reward
      noise), terminated when s' is terminal; invalid actions follow the module rule;
    - time limit: an episode that lasts ``max_steps_in_episode`` steps (1000 by default) is
      truncated: ``truncated`` and ``info["truncated"]`` are True on that step and the env
      resets (the TD learners count these episodes in ``metrics.truncations``); pass
      ``max_steps_in_episode=None`` for no limit (continuing tasks);
    - observation: the state index, [] int32; actions: Discrete(A).

    ``to_mdp(params)`` returns ``params.mdp``, so ``FromMDP(mdp).to_mdp(params) is mdp``.

    Args:
      mdp: the MDP (becomes ``default_params.mdp``).
      max_steps_in_episode: the default time limit (None: none, stored as 2^31 - 1).
    """

    def __init__(self, mdp: MDP, max_steps_in_episode: int | None = 1000):
        if not isinstance(mdp, MDP):
            raise TypeError(f"mdp is a {type(mdp).__name__}, expected a jaxmdp.MDP")
        self.mdp = mdp
        self.max_steps_in_episode = time_limit(max_steps_in_episode)

    @property
    def default_params(self) -> FromMDPParams:
        return FromMDPParams(mdp=self.mdp, max_steps_in_episode=self.max_steps_in_episode)

    def validate_params(self, params: FromMDPParams) -> None:
        super().validate_params(params)
        if is_concrete(params.mdp) and params.mdp.reward.ndim == 2:
            params.mdp.validate()

    def reset_env(self, key, params):
        return tabular_start(jax.random.categorical(key, jnp.log(params.mdp.initial)))

    def step_env(self, key, state, action, params):
        mdp = params.mdp
        valid, safe = valid_action(action, mdp.num_actions, mdp.action_mask[state.state])
        reached = mdp.sample_next_state(key, state.state, safe)
        return tabular_outcome(valid, state, reached, mdp.reward[state.state, safe], mdp.terminal)

    def action_space(self, params=None):
        return Discrete(self.mdp.num_actions)

    def observation_space(self, params=None):
        return Discrete(self.mdp.num_states)

    def to_mdp(self, params: FromMDPParams | None = None) -> MDP:
        params = self.default_params if params is None else params
        return params.mdp


__all__ = [
    "NO_TIME_LIMIT",
    "FromMDP",
    "FromMDPParams",
    "TabularState",
    "tabular_outcome",
    "tabular_start",
    "time_limit",
    "unless_invalid",
    "valid_action",
]
