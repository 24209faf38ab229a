"""fgraph.aif: active inference as a library feature.

- :mod:`fgraph.aif.categorical`: the expected free energy (EFE) of categorical observations,
  term by term (risk, ambiguity, utility, state information gain), for several state factors
  and modalities under the factorised predictive pymdp uses; policies rolled forward,
  batched over leading dimensions (agents x policies).
- :mod:`fgraph.aif.gaussian`: the same terms in closed form for linear-Gaussian observations,
  and the KL complexity of a Gaussian action posterior (:func:`~fgraph.aif.gaussian_kl`;
  :func:`~fgraph.aif.categorical_kl` for a categorical one).
- :mod:`fgraph.aif.policy`: every policy of a depth, the policy posterior
  q(pi) = softmax(-gamma G + log E), first-action marginals and action selection
  (deterministic with ties reported, or alpha-sharpened draws from a seeded key).
- :mod:`fgraph.aif.inference`: the state posterior after one observation per modality.
- :mod:`fgraph.aif.graph`: the model declared as an fgraph planning graph over a horizon
  (``planning_graph``, renderable, its decision step :class:`~fgraph.aif.graph.DecideByEFE`),
  and :class:`~fgraph.aif.graph.GraphPlanner`, which rolls it forward under every policy with
  the compiled core and decides by EFE.
- :mod:`fgraph.aif.pymdp`: pymdp's A, B, C, D conventions (``evaluate_policies``,
  ``from_arrays``), with inputs checked by name before anything runs.

Sign convention: G is the EFE, lower is better (pymdp returns -G as ``neg_efe``).
Everything runs in JAX with 64-bit floats (importing :mod:`fgraph.core` enables them).
"""

from fgraph.aif.categorical import (
    EFETerms,
    categorical_efe,
    categorical_kl,
    policy_efe,
    predict_observations,
    predict_states,
)
from fgraph.aif.gaussian import (
    GaussianEFETerms,
    expected_log_normal,
    gaussian_efe,
    gaussian_kl,
)
from fgraph.aif.policy import (
    ActionChoice,
    action_marginals,
    all_policies,
    policy_posterior,
    select_action,
)

__all__ = [
    "ActionChoice",
    "EFETerms",
    "GaussianEFETerms",
    "action_marginals",
    "all_policies",
    "categorical_efe",
    "categorical_kl",
    "expected_log_normal",
    "gaussian_efe",
    "gaussian_kl",
    "policy_efe",
    "policy_posterior",
    "predict_observations",
    "predict_states",
    "rollout",
    "select_action",
]
