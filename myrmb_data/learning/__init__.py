"""The paper's confidence-based imitation learning on a build: the decision models, the confidence
generator trained by policy gradient and the weighted decision loss (``confidence``), and the decision
experiment that compares its variants (``experiment``, ``myrmb experiment decision``).
"""
