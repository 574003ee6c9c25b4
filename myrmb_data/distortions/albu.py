"""MyRMB's distortions as an albumentations transform (``pip install albumentations``).

    import albumentations as A
    from myrmb_data.distortions.albu import AlbuDistortion
    pipeline = A.Compose([AlbuDistortion("jpeg", severity=(1, 5), p=0.5)], seed=0)

The severity is drawn per image from ``severity`` with albumentations' own generators, so a
``Compose(seed=...)`` makes a pipeline reproducible and its worker seeding applies.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from myrmb_data import distortions as D
from myrmb_data.core.errors import require_extra
from myrmb_data.distortions.transforms import corrupt

A = require_extra("albumentations", "albumentations", "myrmb_data.distortions.albu")


class AlbuDistortion(A.ImageOnlyTransform):
    """Distort the image by a registered MyRMB distortion type at a severity drawn from ``severity``
    (an int or an inclusive ``(lo, hi)`` range of levels 1..5), with probability ``p``."""

    def __init__(self, distortion: str = "gb", severity: int | tuple[int, int] = (1, 5), p: float = 0.5):
        super().__init__(p=p)
        spec = D.get_distortion(distortion)
        lo, hi = (severity, severity) if isinstance(severity, (int, np.integer)) else tuple(severity)
        spec.params(lo), spec.params(hi)  # an unknown type or level is refused here
        self.distortion, self.severity = distortion, (int(lo), int(hi))

    def get_params_dependent_on_data(self, params: dict[str, Any], data: dict[str, Any]) -> dict[str, Any]:
        lo, hi = self.severity
        return {"level": self.py_random.randint(lo, hi), "seed": int(self.random_generator.integers(2**63))}

    def apply(self, img: np.ndarray, level: int = 1, seed: int = 0, **params: Any) -> np.ndarray:
        return corrupt(img, severity=level, corruption_name=self.distortion, rng=np.random.default_rng(seed))

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ("distortion", "severity")
