"""Rover-Tower (Iqbal & Sha 2019, §4.1): MAAC's task whose attention has a right answer, on mpe2's core.

Rovers and towers are paired at random in each episode. A rover cannot see where its goal is;
its tower can, and tells it through one of five messages. Each pair is rewarded by how close its
rover is to the pair's goal landmark. So a rover's only useful input from the other agents is
its own tower's message: the ground truth for its attention (:func:`true_partners`).

It follows MAAC's public code (``envs/mpe_scenarios/multi_speaker_listener.py`` of
shariqiqbal2810/MAAC), written here on mpe2's ``World``, ``Agent``, ``Landmark`` and
``BaseScenario`` as a PettingZoo ``ParallelEnv`` (``parallel_env``), so that
:func:`~torchrl_actor_attn.envs.make_env` wraps it with TorchRL's ``PettingZooWrapper`` like
every mpe2 scenario (groups ``rover`` and ``tower``). Facts taken from it:

* ``n_pairs`` rovers (default 4; movable, not colliding, silent) and as many towers (immovable,
  not colliding, speaking ``dim_c = 5`` messages), all of size 0.075, ``accel`` 1.5,
  ``max_speed`` 1; 6 landmarks of size 0.04; every position uniform in ``[-1, 1]^2`` at reset.
* Each reset shuffles the pairing (tower ``i`` gets rover ``perm[i]``) and gives each tower one
  uniformly drawn goal landmark (two towers may share one).
* A tower observes the one-hot index of its rover, that rover's position and the goal's
  position (``n_pairs + 4`` values); its action is its message (5 discrete actions).
* A rover observes the one-hot index of its tower, that tower's message (the one-hot of its last
  action), its own position and velocity (``n_pairs + 9`` values); its actions are mpe2's five
  moves.
* Both agents of a pair get the pair's reward ``-d2 + 10 [d2 < 1.5 (s_rover + s_goal)]``, with
  ``d2`` the *squared* rover-goal distance: MAAC compares the squared distance with
  ``1.5 x`` the sum of the radii (0.1725), and so does this env.

Where it departs from MAAC's code: the random draws come from the env's own seeded generator
(mpe2's ``np_random``; MAAC draws from numpy's global RNG), so an episode is reproducible from its
reset seed; agents are named ``rover_i`` / ``tower_i`` (MAAC: ``agent i``), so that TorchRL groups
them; the number of pairs and of landmarks are arguments (MAAC fixes 4 and 6).
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import EzPickle
from mpe2._mpe_utils.core import Agent, Landmark, World
from mpe2._mpe_utils.scenario import BaseScenario
from mpe2._mpe_utils.simple_env import SimpleEnv, make_env
from pettingzoo.utils.conversions import parallel_wrapper_fn

__all__ = ["RoverTowerScenario", "env", "parallel_env", "raw_env", "true_partners"]

#: mpe2-style palette for the goal landmarks (a rover wears its goal's colour, lightened).
_COLORS = np.array([[0.65, 0.15, 0.15], [0.15, 0.65, 0.15], [0.15, 0.15, 0.65], [0.65, 0.65, 0.15],
                    [0.65, 0.15, 0.65], [0.15, 0.65, 0.65], [0.45, 0.3, 0.15], [0.3, 0.3, 0.3]])
MESSAGES = 5
BONUS, BONUS_RADIUS_FACTOR = 10.0, 1.5


class RoverTowerScenario(BaseScenario):
    """The scenario: world, reset, rewards and observations (see the module docstring).

    Args:
        n_pairs: rover-tower pairs (>= 1).
        n_landmarks: landmarks the goals are drawn from (>= 1).
    """

    def __init__(self, n_pairs: int = 4, n_landmarks: int = 6) -> None:
        for value, name in ((n_pairs, "n_pairs"), (n_landmarks, "n_landmarks")):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        self.n_pairs, self.n_landmarks = n_pairs, n_landmarks

    def make_world(self) -> World:
        world = World()
        world.dim_c = MESSAGES
        world.rovers, world.towers = [], []
        for kind, group in (("rover", world.rovers), ("tower", world.towers)):
            for i in range(self.n_pairs):
                agent = Agent()
                agent.name = f"{kind}_{i}"
                agent.i = i
                agent.collide = False
                agent.size = 0.075
                agent.accel = 1.5
                agent.initial_mass = 1.0
                agent.max_speed = 1.0
                agent.movable = kind == "rover"
                agent.silent = kind == "rover"
                group.append(agent)
        world.agents = world.rovers + world.towers
        world.landmarks = [Landmark() for _ in range(self.n_landmarks)]
        for i, landmark in enumerate(world.landmarks):
            landmark.name = f"landmark {i}"
            landmark.collide = False
            landmark.movable = False
            landmark.size = 0.04
            landmark.color = _COLORS[i % len(_COLORS)]
        return world

    def reset_world(self, world: World, np_random: np.random.Generator) -> None:
        pairing = np_random.permutation(self.n_pairs)  # tower i <-> rover pairing[i]
        for i, tower in enumerate(world.towers):
            rover = world.rovers[int(pairing[i])]
            tower.rover, rover.tower = rover, tower
            tower.goal = world.landmarks[int(np_random.integers(self.n_landmarks))]
            tower.color = np.array([0.25, 0.25, 0.25])
            rover.color = tower.goal.color + 0.25
        for agent in world.agents:
            agent.state.p_pos = np_random.uniform(-1, +1, world.dim_p)
            agent.state.p_vel = np.zeros(world.dim_p)
            agent.state.c = np.zeros(world.dim_c)
        for landmark in world.landmarks:
            landmark.state.p_pos = np_random.uniform(-1, +1, world.dim_p)
            landmark.state.p_vel = np.zeros(world.dim_p)

    @staticmethod
    def pair_reward(tower: Agent) -> float:
        """The reward of ``tower``'s pair: minus the squared rover-goal distance, +10 when close."""
        d2 = float(np.sum(np.square(tower.rover.state.p_pos - tower.goal.state.p_pos)))
        return -d2 + (BONUS if d2 < BONUS_RADIUS_FACTOR * (tower.rover.size + tower.goal.size) else 0.0)

    def reward(self, agent: Agent, world: World) -> float:
        return self.pair_reward(agent if not agent.movable else agent.tower)

    def benchmark_data(self, agent: Agent, world: World) -> float:
        return self.reward(agent, world)

    def observation(self, agent: Agent, world: World) -> np.ndarray:
        if agent.movable:  # a rover: its tower's index and message, its own position and velocity
            tower = agent.tower
            return np.concatenate([np.arange(self.n_pairs) == tower.i, tower.state.c, agent.state.p_pos,
                                   agent.state.p_vel]).astype(np.float32)
        # a tower: its rover's index, the rover's position and the goal's
        return np.concatenate([np.arange(self.n_pairs) == agent.rover.i, agent.rover.state.p_pos,
                               agent.goal.state.p_pos]).astype(np.float32)


class raw_env(SimpleEnv, EzPickle):
    """Rover-Tower as an mpe2 ``SimpleEnv`` (PettingZoo AEC); :func:`parallel_env` is its parallel form."""

    def __init__(self, n_pairs: int = 4, n_landmarks: int = 6, max_cycles: int = 25,
                 continuous_actions: bool = False, render_mode: str | None = None,
                 dynamic_rescaling: bool = True) -> None:
        EzPickle.__init__(self, n_pairs=n_pairs, n_landmarks=n_landmarks, max_cycles=max_cycles,
                          continuous_actions=continuous_actions, render_mode=render_mode,
                          dynamic_rescaling=dynamic_rescaling)
        scenario = RoverTowerScenario(n_pairs, n_landmarks)
        world = scenario.make_world()
        SimpleEnv.__init__(self, scenario=scenario, world=world, render_mode=render_mode, max_cycles=max_cycles,
                           continuous_actions=continuous_actions, dynamic_rescaling=dynamic_rescaling)
        self.metadata["name"] = "rover_tower_v0"


env = make_env(raw_env)
parallel_env = parallel_wrapper_fn(env)


def true_partners(world: World) -> dict[str, str]:
    """Whom each agent should attend to in this episode: every rover its tower, every tower its rover.

    Example:
        >>> from torchrl_actor_attn.envs import make_env
        >>> from torchrl_actor_attn.envs.utils import env_world
        >>> env = make_env("rover_tower", seed=0)
        >>> _ = env.reset(seed=0)
        >>> partners = true_partners(env_world(env))
        >>> sorted(partners)[:2], partners[partners["rover_0"]]
        (['rover_0', 'rover_1'], 'rover_0')
    """
    partners = {}
    for tower in world.towers:
        partners[tower.name], partners[tower.rover.name] = tower.rover.name, tower.name
    return partners
