"""`AifAgent`: the paper's agent for the closed loop (Sec. III–IV), batched over runs.

At each slot t the agent (i) receives the measurement (y_t, Σ̂_t) taken with k_t, (ii) updates
its belief q(s_t) with the executed u_{t−1} (:func:`fgraph_models.isac.infer`, the inference
schedule), (iii) plans (:func:`fgraph_models.isac.plan`, the planning schedule), and (iv) returns
the
plan whose ``u`` (u*_t) is sent to the ME and whose ``k`` (k*_{t+1}) configures the next
measurement. It keeps no hidden randomness: the belief and the time index are its only state.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.inference import check_belief, infer
from fgraph_models.isac.model.planning import Plan, plan

__all__ = ["CIRCLED", "AifAgent", "planning_message_numbers", "render_stage"]

CIRCLED = {i: chr(0x2460 + i - 1) for i in range(1, 11)}  # ① … ⑩
_SUBSCRIPTS = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")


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

    def render(self, stage: str = "planning", horizon: int = 3, path=None, fmt: str = "svg",
               panel: str = "a"):
        """Draw the agent's graph with the message numbering of the paper's Fig. 3.

        ``stage="planning"``: the planning graph over ``horizon`` slices, edges labelled with the
        circled numbers of Fig. 3 ``panel`` "a" (backward pass ①–⑩), "b" (forward pass for u*)
        or "c" (forward pass for k*), subscripted by the slice; ``stage="inference"``: the
        inference slice numbered in its schedule's order. Returns a ``graphviz.Source``; with
        ``path``, also writes the file atomically (``fmt``: "svg", "png", "pdf" or "dot").
        """
        return render_stage(self.config, stage, horizon, path, fmt, panel)


def render_stage(config: IsacConfig, stage: str = "planning", horizon: int = 3, path=None,
                 fmt: str = "svg", panel: str = "a"):
    """The drawing behind :meth:`AifAgent.render` (see there); returns a ``graphviz.Source``."""
    import graphviz

    from fgraph.render import to_dot
    from fgraph_models.isac.model.graph import inference_graph, inference_schedule, planning_graph

    if stage == "planning":
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"render: horizon must be a positive int, got {horizon!r}")
        graph = planning_graph(config, horizon)
        dot = _label_edges(graph, to_dot(graph), planning_message_numbers(horizon, panel))
    elif stage == "inference":
        dot = to_dot(inference_graph(config), inference_schedule())
    else:
        raise ValueError(f"render: stage must be 'planning' or 'inference', got {stage!r}")
    source = graphviz.Source(dot)
    if path is not None:
        _write(source, path, fmt)
    return source


def _label_edges(graph, dot: str, labels: dict[tuple[str, str], str]) -> str:
    """Put the paper's numbers on the (undirected) edges of fgraph's deterministic DOT text."""
    per_edge: dict[tuple[str, str], list[str]] = {}
    for (a, b), label in labels.items():
        edge = (a, b) if a in graph.factors else (b, a)  # (factor, variable)
        per_edge.setdefault(edge, []).append(label)
    for (factor, var), items in per_edge.items():
        plain = f'  "{factor}" -- "{var}";'
        if plain not in dot:
            raise ValueError(f"render: no edge {factor} -- {var} in the drawing")
        label = " ".join(items).replace('"', '\\"')
        dot = dot.replace(plain, f'  "{factor}" -- "{var}" [label="{label}"];')
    return dot


def _write(dot, path, fmt: str) -> None:
    from pathlib import Path

    path = Path(path)
    if fmt not in ("svg", "png", "pdf", "dot"):
        raise ValueError(f"render: fmt must be svg, png, pdf or dot, got {fmt!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    data = dot.source.encode() if fmt == "dot" else dot.pipe(format=fmt)  # graphviz.Source
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_bytes(data)
        tmp.replace(path)  # atomic: no half-written drawing is left behind
    finally:
        tmp.unlink(missing_ok=True)


def planning_message_numbers(T: int, panel: str = "a") -> dict[tuple[str, str], str]:
    """The paper's Fig. 3 numbering of the planning messages, per slice.

    ``panel`` "a": the backward pass (①–④ goal priors into the observation factor, ⑤ its
    message to s, ⑥ the message from the future, ⑦ = ⑤ × ⑥ into the transition, ⑨ the control
    prior, ⑩ the transition's message back); "b": the forward pass for u* (⑧ forward belief,
    ⑦ backward total, ⑩ the transition's message to u, ⑨ the prior); "c": the forward pass
    for k* (①–③ belief, decided control and prediction, ④ the backward message, ⑤ the fused
    message into the observation factor, ⑥ the observation goal prior, ⑧ the evidence on k,
    ⑨ the sensing prior). Keys are (factor, variable) for factor→variable messages and
    (variable, factor) for the implicit variable→factor ones; values are the circled numbers,
    subscripted by the slice's time index when T > 1 (e.g. "⑤₃" for the message to s_3).
    """
    if panel not in ("a", "b", "c"):
        raise ValueError(f"render: panel must be 'a', 'b' or 'c' (Fig. 3), got {panel!r}")
    out: dict[tuple[str, str], str] = {}

    def put(key: tuple[str, str], number: int, tag: str) -> None:
        label = CIRCLED[number] + tag
        out[key] = f"{out[key]} {label}" if key in out else label

    for j in range(T, 0, -1):
        tag = str(j).translate(_SUBSCRIPTS) if T > 1 else ""
        nxt = "terminal" if j == T else f"transition{j}"
        if panel == "a":
            put((f"prior_y{j}", f"y{j}"), 1, tag)
            put((f"y{j}", f"observation{j}"), 2, tag)
            put((f"prior_k{j}", f"k{j}"), 3, tag)
            put((f"k{j}", f"observation{j}"), 4, tag)
            put((f"observation{j}", f"s{j}"), 5, tag)
            put((nxt, f"s{j}"), 6, tag)  # ⑥ at s_j is ⑩ of slice j + 1 (the same message)
            put((f"s{j}", f"transition{j - 1}"), 7, tag)
            put((f"prior_u{j - 1}", f"u{j - 1}"), 9, tag)
            put((f"transition{j - 1}", f"s{j - 1}"), 10, tag)
        elif panel == "b":
            put((f"s{j - 1}", f"transition{j - 1}"), 8, tag)
            put((f"s{j}", f"transition{j - 1}"), 7, tag)
            put((f"transition{j - 1}", f"u{j - 1}"), 10, tag)
            put((f"prior_u{j - 1}", f"u{j - 1}"), 9, tag)
        else:
            put((f"s{j - 1}", f"transition{j - 1}"), 1, tag)
            put((f"u{j - 1}", f"transition{j - 1}"), 2, tag)
            put((f"transition{j - 1}", f"s{j}"), 3, tag)
            put((nxt, f"s{j}"), 4, tag)
            put((f"s{j}", f"observation{j}"), 5, tag)
            put((f"prior_y{j}", f"y{j}"), 6, tag)
            put((f"observation{j}", f"k{j}"), 8, tag)
            put((f"prior_k{j}", f"k{j}"), 9, tag)
    return out
