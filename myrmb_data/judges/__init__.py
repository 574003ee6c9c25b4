"""The judges: the frozen reference policies whose embeddings label a build.

- ``policy``: Luo et al.'s decision-making architectures (the judges', and the decision and learned IQA
  models' backbones);
- ``reference``: training, saving and loading a reference policy (``myrmb train-reference-policy``);
- ``frozen``: the shipped panel, pinned by SHA-256 (``myrmb weights status``);
- ``report``: how competent a build's judge is and what its label means per sample (``myrmb stats``);
- ``panel_harm``: a panel's label against every judge's decisions (``myrmb panel-harm``).
"""
