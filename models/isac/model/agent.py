"""`AifAgent`: the paper's agent for the closed loop (Sec. III–IV), batched over runs.

At each slot t the agent (i) receives the measurement (y_t, Σ̂_t) taken with k_t, (ii) updates
its belief q(s_t) with the executed u_{t−1} (:func:`fgraph_models.isac.infer`, the inference
schedule), (iii) plans (:func:`fgraph_models.isac.plan`, the planning schedule), and (iv)
returns the plan whose ``u`` (u*_t) is sent to the ME and whose ``k`` (k*_{t+1}) configures the next
measurement. It keeps no hidden randomness: the belief and the time index are its only state.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.inference import check_belief, infer
from fgraph_models.isac.model.planning import Plan, plan

__all__ = ["AifAgent"]


class AifAgent:
    """The AIF agent of the paper, holding the config, the CKM and a batch of beliefs.

    Parameters
    ----------
    config:
        The model (:class:`IsacConfig`); ``config.horizon`` is the planning horizon T.
    ckm:
        ``ckm(positions (n, 2), k (n,)) -> variances (n, 2)`` (eq. ``cov_pred``).
    batch_shape:
        Leading dims of the runs this agent steps together (e.g. ``(n_seeds,)``).
    mean, cov:
        Initial belief q(s_0); defaults to ``config.initial_belief()`` broadcast over the batch.

    Examples
    --------
    >>> agent = AifAgent(IsacConfig(), ckm, batch_shape=(10,))   # doctest: +SKIP
    >>> p = agent.plan()                  # u*_0, k*_1 from q(s_0)
    >>> y, S = sensor.measure(true_positions, p.k, rng)          # doctest: +SKIP
    >>> p = agent.step(y, S)              # infer q(s_1) with u*_0, then plan u*_1, k*_2
    """

    def __init__(self, config: IsacConfig, ckm: Callable, batch_shape: tuple[int, ...] = (),
                 mean=None, cov=None) -> None:
        if not callable(ckm):
            raise ValueError(f"AifAgent: ckm must be callable, got {type(ckm).__name__}")
        self.config = config
        self.ckm = ckm
        m0, P0 = config.initial_belief()
        mean = m0 if mean is None else mean
        cov = P0 if cov is None else cov
        batch_shape = tuple(batch_shape)
        try:
            mean = np.broadcast_to(np.asarray(mean, float), (*batch_shape, 4)).copy()
            cov = np.broadcast_to(np.asarray(cov, float), (*batch_shape, 4, 4)).copy()
        except ValueError:
            raise ValueError(f"AifAgent: initial belief mean {np.shape(mean)} / cov "
                             f"{np.shape(cov)} do not broadcast to batch_shape {batch_shape} "
                             "with a 4-D state") from None
        self.mean, self.cov = check_belief(mean, cov, name="AifAgent initial belief")
        self.t = 0
        self.last_plan: Plan | None = None

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.mean.shape[:-1]

    def plan(self, desired=None) -> Plan:
        """Plan at the current slot t from q(s_t); ``desired`` defaults to the reference's
        y^des_{t+1 … t+T} (shared by the whole batch)."""
        if desired is None:
            desired = self.config.desired_window(self.t)
        self.last_plan = plan(self.mean, self.cov, desired, self.ckm, self.config)
        return self.last_plan

    def observe(self, y, obs_cov, u=None) -> None:
        """Inference stage: q(s_{t+1}) from q(s_t), the executed control ``u`` (default: the last
        plan's u*_t) and the measurement (y_{t+1}, Σ̂_{t+1}); advances t."""
        if u is None:
            if self.last_plan is None:
                raise ValueError("AifAgent.observe: no control given and no plan made yet")
            u = self.last_plan.u
        self.mean, self.cov = infer(self.mean, self.cov, u, y, obs_cov, self.config)
        self.t += 1

    def step(self, y, obs_cov, u=None, desired=None) -> Plan:
        """One closed-loop slot: :meth:`observe` then :meth:`plan`."""
        self.observe(y, obs_cov, u)
        return self.plan(desired)

    def render(self, path, stage: str = "planning", horizon: int = 3, **options):
        """Draw the agent's planning graph over ``horizon`` slices as the paper's Fig. 3 (three
        panels: the backward pass, the forward pass for u, the forward pass for k), or its
        inference slice (``stage="inference"``), to ``path`` with :func:`fgraph.render.render`
        (``options``: its ``style``, ``panels``, ``legend``, ``format``). Returns the path."""
        from fgraph.render import render
        from fgraph_models.isac.model.graph import (
            inference_graph,
            inference_schedule,
            planning_graph,
            planning_passes,
            planning_schedule,
        )

        if stage == "planning":
            if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
                raise ValueError(f"render: horizon must be a positive int, got {horizon!r}")
            return render(planning_graph(self.config, horizon), path, planning_schedule(horizon),
                          passes=planning_passes(horizon), **options)
        if stage == "inference":
            return render(inference_graph(self.config), path, inference_schedule(),
                          chain=("s_prev", "s"), **options)
        raise ValueError(f"render: stage must be 'planning' or 'inference', got {stage!r}")
