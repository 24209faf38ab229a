"""The planning call as one jitted JAX function: the planning program, the read-out of the
actions, the expected free energy and the inspection quantities (Sec. IV-B).

:func:`plan_function` returns, per (config, T), a :class:`PlanCall`: ``jax.jit`` of a pure
function of the call's arrays (the belief, the desired window, the CKM variances), compiled
once per batch shape, whose results come back to the host as ONE array (one transfer instead
of one per field, which for a single agent cost more than half the compiled call's time) and
are split there into numpy views. Inside it, the planning schedule runs as
:meth:`fgraph.core.Program.function` (every other parameter a constant), and everything the
:class:`~fgraph_models.isac.model.planning.Plan` holds is read from that run's messages with
the products and conversions of :mod:`fgraph.core` (q(u_τ) = ⑨ × ⑩, q(k_{τ+1}) = p_k × ⑧,
the forward belief, the fused belief, the backward messages, and ⑦ = ⑤ × ⑥ with ⑤ the
observation factor's rule on the goal priors' messages, as the backward pass ran it), in the
compiled layout (batch last), then returned batch-first.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fgraph.core.messages import as_canonical, as_moment, to_compiled
from fgraph.core.params import prepare
from fgraph.core.products import multiply
from fgraph.core.rules import lookup
from fgraph.core.xla import jit
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.efe import efe_batch_last
from fgraph_models.isac.model.graph import model_config, planning_program

__all__ = ["PlanCall", "plan_function", "plan_parameters"]


def plan_parameters(config: IsacConfig, T: int) -> dict[str, tuple[str, ...]]:
    """The planning graph's per-call arrays: the belief, the observation factors' CKM tables
    (dense ``(|K|, 2, 2)``), the observation goal priors' means, and the arrays of the two
    diffuse constants where they are finite (the terminal belief's covariance σ₀² I, the
    observations' nullspace precision σ⁻² (I − C⁺C)), so that configs differing only in
    their values share one compiled program."""
    params: dict[str, tuple[str, ...]] = {"belief": ("mean", "cov")}
    if config.sigma0_2 is not None:
        params["terminal"] = ("cov",)
    for j in range(1, T + 1):
        params[f"observation{j}"] = ("table",) if config.sigma2 is None else ("table",
                                                                              "null_prec")
        params[f"prior_y{j}"] = ("mean",)
    return params


class PlanCall:
    """One planning structure's compiled call: ``call(mean (n, 4), cov (n, 4, 4), desired
    (n or none, T, 2), var (n or none, T, |K|, 2)) -> dict`` of batch-first numpy arrays (the
    fields of :class:`~fgraph_models.isac.model.planning.Plan` and ``status``, the
    per-element report of a non-finite message), and :meth:`device` / :meth:`lower` for
    timing and inspecting the jitted function itself."""

    def __init__(self, jitted: Any, diffuse: dict[str, Any], layouts: dict) -> None:
        self.jitted, self.diffuse, self._layouts = jitted, diffuse, layouts

    def device(self, mean: Any, cov: Any, desired: Any, var: Any) -> Any:
        """The jitted call: every result in one flat float64 device array."""
        return self.jitted(mean, cov, desired, var, diffuse=self.diffuse)

    def lower(self, mean: Any, cov: Any, desired: Any, var: Any) -> Any:
        """``jax.jit(...).lower`` of the call on these arrays (for its size or its compile)."""
        return self.jitted.lower(mean, cov, desired, var, diffuse=self.diffuse)

    def __call__(self, mean: Any, cov: Any, desired: Any, var: Any) -> dict[str, np.ndarray]:
        flat = np.asarray(self.device(mean, cov, desired, var))
        layout = self._layouts[tuple(np.shape(a) for a in (mean, cov, desired, var))]
        out, start = {}, 0
        for name, shape, dtype in layout:
            size = math.prod(shape)
            out[name] = flat[start:start + size].reshape(shape).astype(dtype, copy=False)
            start += size
        return out


def plan_function(config: IsacConfig, T: int) -> PlanCall:
    """The :class:`PlanCall` of ``config``'s planning structure at horizon T, compiled once per
    structure (:func:`~fgraph_models.isac.model.graph.model_config` with the diffuse constants'
    values left out, T) and, by ``jax.jit``, per shape."""
    return _bound(model_config(config), int(T))


@lru_cache(maxsize=256)
def _bound(config: IsacConfig, T: int) -> PlanCall:
    """The structure's jitted call with this config's diffuse arrays (from the declared
    planning graph's parameters) bound."""
    structure = config.replace(sigma2=None if config.sigma2 is None else 1.0,
                               sigma0_2=None if config.sigma0_2 is None else 1.0)
    declared = prepare(planning_program(config, T), None, check=False)[0]["f"]
    diffuse = {}
    if config.sigma0_2 is not None:
        diffuse["terminal"] = declared["terminal"]["cov"]
    if config.sigma2 is not None:
        diffuse["null_prec"] = declared["observation1"]["null_prec"]
    jitted, layouts = _plan_function(structure, T)
    return PlanCall(jitted, diffuse, layouts)


@lru_cache(maxsize=64)
def _plan_function(config: IsacConfig, T: int) -> Any:
    program = planning_program(config, T)
    f = program.function(plan_parameters(config, T))
    labels = jnp.asarray(config.K())

    def planned(mean: Any, cov: Any, desired: Any, var: Any,
                diffuse: dict[str, Any]) -> dict[str, Any]:
        eye = jnp.eye(2)
        values: dict[str, dict[str, Any]] = {"belief": {"mean": mean, "cov": cov}}
        if "terminal" in diffuse:
            values["terminal"] = {"cov": diffuse["terminal"]}
        for j in range(1, T + 1):
            values[f"observation{j}"] = {"table": var[..., j - 1, :, :, None] * eye}
            if "null_prec" in diffuse:
                values[f"observation{j}"]["null_prec"] = diffuse["null_prec"]
            values[f"prior_y{j}"] = {"mean": desired[..., j - 1, :]}
        batch = f.batch_shape(values)
        n = int(np.prod(batch)) if batch else 1
        out = f(values)
        msg, dec = out.messages, out.decisions

        def stack(items: list[Any]) -> Any:  # over the horizon: (*core, T * n)
            return _stack(items, n)

        def steps(a: Any, core: int) -> Any:  # (*core, T * n) to batch-first (*batch, T, *core)
            a = jnp.moveaxis(a.reshape(*a.shape[:-1], -1, n), (-1, -2), (0, 1))
            return a.reshape(*batch, *a.shape[1:])

        hor, nxt = range(T), range(1, T + 1)
        # the actions and their posteriors q(u_τ) = ⑩ × ⑨, q(k_{τ+1}) = ⑧ × p_k
        q_u = as_moment(multiply([stack([msg[(f"transition{j}", f"u{j}")] for j in hor]),
                                  stack([msg[(f"prior_u{j}", f"u{j}")] for j in hor])]))
        q_k = multiply([stack([msg[(f"observation{j}", f"k{j}")] for j in nxt]),
                        stack([msg[(f"prior_k{j}", f"k{j}")] for j in nxt])])
        u = stack([dec[f"u{j}"].value for j in hor])
        k = labels[stack([dec[f"k{j}"].index[None] for j in nxt])[0]]
        # the states: forward beliefs ⑧, fused beliefs, backward messages ⑩ (⑥), totals ⑦
        pred = stack([as_moment(msg[(f"transition{j - 1}", f"s{j}")]) for j in nxt])
        future = [as_canonical(msg[(f"transition{j}", f"s{j}")]) for j in range(1, T)]
        future = stack([*future, as_canonical(msg[("terminal", f"s{T}")])])
        fwd = as_moment(multiply([pred, stack([msg[(f"observation{j}", f"s{j}")] for j in nxt])]))
        fuse = as_moment(multiply([pred, future]))
        bw0 = as_canonical(msg[("transition0", "s0")])
        # ⑤ as the backward pass ran it: the observation rule on the goal priors' messages
        y_bw = stack([msg[(f"prior_y{j}", f"y{j}")] for j in nxt])
        k_bw = stack([msg[(f"prior_k{j}", f"k{j}")] for j in nxt])
        five = lookup("SwitchingGaussianObservation", "x", (y_bw, k_bw),
                      "planning: observation -> s")
        five = five(stack([out.params[f"observation{j}"] for j in nxt]), y_bw, k_bw)
        tot = as_canonical(multiply([five, future]))
        # the expected free energy of the actions (eq. efe), on (*core, T, n)
        s0 = as_moment(msg[("belief", "s0")])

        def horizon(a: Any) -> Any:
            return jnp.moveaxis(a.reshape(*a.shape[:-1], T, n), -2, 0)

        G = efe_batch_last(s0.mean, s0.cov, horizon(u), horizon(q_u.cov), horizon(q_k.log_p),
                           to_compiled(desired, 2, batch), to_compiled(var, 3, batch), config)
        res = {
            "u_horizon": steps(u, 1), "u_cov": steps(q_u.cov, 2), "k_horizon": steps(k, 0),
            "log_q_k_horizon": steps(q_k.log_p, 1),
            "efe_steps": jnp.moveaxis(G, 0, -1).reshape(*batch, T),
            "forward_mean": _with_first(s0.mean, steps(fwd.mean, 1), batch, n),
            "forward_cov": _with_first(s0.cov, steps(fwd.cov, 2), batch, n),
            "fuse_mean": steps(fuse.mean, 1), "fuse_cov": steps(fuse.cov, 2),
            "predicted_positions": steps(pred.mean[:2], 1),
            "bw_eta": _with_first(bw0.eta, steps(future.eta, 1), batch, n),
            "bw_precision": _with_first(bw0.prec, steps(future.prec, 2), batch, n),
            "tot_eta": steps(tot.eta, 1), "tot_precision": steps(tot.prec, 2),
            "ckm_var": jnp.broadcast_to(var, (*batch, *var.shape[-3:])),
            "status": out.status,
        }
        # one flat float64 array (labels and status are small integers, exact in float64);
        # the layout is recorded per argument shape while tracing
        names = sorted(res)
        layouts[tuple(jnp.shape(a) for a in (mean, cov, desired, var))] = [
            (name, res[name].shape, np.dtype(res[name].dtype)) for name in names]
        return jnp.concatenate([jnp.ravel(res[name]).astype(jnp.float64) for name in names])

    layouts: dict = {}
    return jit(planned), layouts


def _stack(items: list[Any], n: int) -> Any:
    """Same-typed messages (pytrees) in the compiled layout ``(*core, B or 1)``, broadcast to
    ``B = n`` and stacked into one ``(*core, len(items) * n)``: the horizon joins the batch
    axis, so each product and conversion below runs once for the whole horizon."""

    def one(*leaves: Any) -> Any:
        leaves = [jnp.broadcast_to(a, (*a.shape[:-1], n)) for a in leaves]
        return jnp.stack(leaves, axis=-2).reshape(*leaves[0].shape[:-1], -1)

    return jax.tree_util.tree_map(one, *items)


def _with_first(first: Any, rest: Any, batch: tuple[int, ...], n: int) -> Any:
    """``first (*core, B or 1)`` (at τ = t) before ``rest (*batch, T, *core)``."""
    first = jnp.moveaxis(jnp.broadcast_to(first, (*first.shape[:-1], n)), -1, 0)
    first = first.reshape(*batch, 1, *first.shape[1:])
    return jnp.concatenate([first, rest], axis=len(batch))
