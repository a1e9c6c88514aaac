"""A pouring task: which container, which material, how much is in it and how much to pour."""

from __future__ import annotations

from dataclasses import dataclass

from pourcli.containers import Container, Material


@dataclass(frozen=True)
class PourTask:
    container: Container
    material: Material
    initial_g: float  # f_total: mass in the source container before the pour
    target_g: float  # f_2pour: the intended poured mass (NaN for an unsupervised demo)

    @property
    def static_features(self) -> tuple[float, float, float, float]:
        """[f_total, f_2pour, H, kappa] as the model sees them (grams, mm, 1/mm)."""
        return (self.initial_g, self.target_g, self.container.H_mm, self.container.kappa_per_mm)
