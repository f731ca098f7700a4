"""Beam and sphere normalisations that disagree beyond twice their combined σ are a warning, not a note."""

from __future__ import annotations

from phasecat.pipelines.extract.quality import channel_flags
from phasecat.schemas import Channel, ChannelDiagnostics


def _flags(disagreement: float | None, sigma: float | None) -> list[tuple[str, str]]:
    diag = ChannelDiagnostics(channel=Channel.G, theta_min=0.1, theta_max=1.0, n_measured=80,
                              normalisation_disagreement=disagreement, normalisation_disagreement_sigma=sigma)
    flags = channel_flags("G", diag, None, coef=None, depth_mm=10.0, ms=None, spot_mm=0.7)
    return [(f.severity, f.message) for f in flags if f.code == "normalisation_disagreement"]


def test_beyond_its_sigma_is_a_warning_naming_both_numbers() -> None:
    [(severity, message)] = _flags(-0.264, 0.08)
    assert severity == "warning" and "-26.4 % ± 8.0 % (1σ), 3.3σ" in message, message


def test_within_its_sigma_is_a_note_only_when_large() -> None:
    assert _flags(-0.15, 0.2) == [("info", "beam and sphere normalisations differ by -15.0 % ± 20.0 % (1σ), "
                                           "within twice its uncertainty")]
    # between 1σ and 2σ: a third of correct extractions land there, so no warning
    assert [s for s, _ in _flags(-0.15, 0.10)] == ["info"]
    assert _flags(0.02, 0.05) == [] and _flags(None, None) == []


def test_without_a_sigma_a_large_disagreement_stays_a_note() -> None:
    assert [s for s, _ in _flags(0.2, None)] == ["info"]
