"""Built-in plugin: learned task and intention estimation (the paper's GNN and baselines).

Importing this package is cheap: torch is imported only by the modules that build or
run a model (``models``, ``train``, ``intention``), and only when they are used.
"""

from __future__ import annotations

from subta.plugins import hookimpl


@hookimpl
def subta_register_components(register):
    from subta_learning.oracle import OracleIntention, OracleParams
    from subta_learning.plugin_params import GnnIntentionParams

    register("intention", "gnn", _build_gnn, params=GnnIntentionParams,
             description="Learned task and per-hand action estimator (attention-graph GNN, paper Sec. III-A); "
                         "needs torch and a checkpoint from `subta intention train`.")
    register("intention", "oracle", OracleIntention, params=OracleParams,
             description="Ground truth as intention: the session's task (with its overlaps) and the "
                         "operator's action labels. Every output is marked source=oracle.")


def _build_gnn(params):
    from subta_learning.intention import GnnIntention  # imports torch

    return GnnIntention(params)
