"""Build presets: every number a build depends on, in one place. Look one up with ``get_preset(name)``."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from myrmb_data.errors import MyRMBError


@dataclass(frozen=True)
class PolicyTraining:
    """How a reference policy is trained on clean data of its own (the source's "policy" stream)."""

    n_train: int  # clean samples rendered for training (separate from the references)
    n_val: int  # clean held-out samples, for the accuracy / MAE the checkpoint records
    steps: int
    batch: int
    lr: float
    weight_decay: float = 1e-4
    bf16: bool = True  # bf16 autocast for training speed; labels are always computed in fp32


@dataclass(frozen=True)
class Preset:
    name: str
    n_high: int  # reference samples per task
    n_low: int
    types: tuple[str, ...] = ("agn", "gb", "mb", "jpeg", "md")
    levels: tuple[int, ...] = (1, 2, 3, 4, 5)
    split: tuple[float, float, float] = (0.6, 0.2, 0.2)  # train / val / test, by reference
    # Sized for a 2-core CPU: 300 AdamW steps of 32 clean samples (one-cycle schedule, peak lr 1e-3).
    policy_high: PolicyTraining = field(default_factory=lambda: PolicyTraining(3000, 400, 300, 32, 1e-3))
    policy_low: PolicyTraining = field(default_factory=lambda: PolicyTraining(3000, 400, 300, 32, 1e-3))
    chunk: int = 16  # references processed together (memory is bounded by this, not by the dataset size)

    def count(self, task: str) -> int:
        return self.n_high if task == "high" else self.n_low

    def policy(self, task: str) -> PolicyTraining:
        return self.policy_high if task == "high" else self.policy_low

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS: dict[str, Preset] = {
    "paper": Preset("paper", 1192, 1000),
    "tiny": Preset(
        "tiny",
        10,
        10,
        policy_high=PolicyTraining(48, 24, 4, 8, 1e-3),
        policy_low=PolicyTraining(48, 24, 4, 8, 1e-3),
        chunk=4,
    ),
}


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise MyRMBError(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}") from None
