"""The plant family as a sweep spec: [sweep] family = SEED (and families = [...])."""

import pytest

from plant_sim.family import COUNTS, plant_family
from scan_cycle.sweep.engine import run_sweep
from scan_cycle.sweep.family import family_config
from scan_cycle.sweep.spec import SweepSpecError, load_sweep_spec, parse_sweep_spec


def test_family_spec_gives_the_family_plants_with_their_configs():
    spec = parse_sweep_spec("[sweep]\nfamily = 1\nfamilies = ['lag', 'fopdt']\n"
                            "noise_fraction = [0.0, 0.01]\nseeds = 2\n")
    plants = plant_family(1, ("fopdt", "lag"))
    assert [v.plant for v in spec.variants] == [p.name for p in plants]
    for v, fp in zip(spec.variants, plants, strict=True):
        assert v.config == family_config(fp)
        assert spec.noise_levels(v) == (0.0, pytest.approx(0.01 * fp.kb))
    assert len(spec.tasks()) == len(plants) * (1 + 2)
    sopdt = [v for v in parse_sweep_spec("[sweep]\nfamily = 3\nfamilies = ['sopdt']\n")
             .variants]
    assert len(sopdt) == COUNTS["sopdt"] and all(v.sopdt is not None for v in sopdt)


def test_family_spec_with_a_grid():
    spec = parse_sweep_spec("[sweep]\nfamily = 1\nfamilies = ['lag']\n[grid]\ndelay = [1.0]\n"
                            "gain = [1.0, 2.0]\n")
    assert len(spec.variants) == 2 * COUNTS["lag"]
    a, b = spec.variants[:2]
    assert b.config.plant.gain == pytest.approx(2.0 * a.config.plant.gain)
    assert b.config.source == "lag-01 (gain x2, time constants x1, delay x1)"


@pytest.mark.parametrize("text, message", [
    ("[sweep]\nfamily = 1\nplants = ['a.toml']\n", "plants or family, not both"),
    ("[sweep]\nfamilies = ['lag']\n", "plants is required"),
    ("[sweep]\nplants = ['a.toml']\nfamilies = ['lag']\n", "families needs family"),
    ("[sweep]\nfamily = -1\n", "family must be the family's seed"),
    ("[sweep]\nfamily = true\n", "family must be the family's seed"),
    ("[sweep]\nfamily = 1\nfamilies = []\n", "families must be a non-empty list"),
    ("[sweep]\nfamily = 1\nfamilies = ['lag', 'nope']\n", "unknown family 'nope'"),
])
def test_family_spec_errors(text, message):
    with pytest.raises(SweepSpecError, match=message):
        parse_sweep_spec(text)


def test_the_shipped_family_sweep_spec():
    from pathlib import Path

    spec = load_sweep_spec(Path(__file__).resolve().parents[2] / "configs" / "sweep_family.toml")
    assert len(spec.variants) == sum(COUNTS.values()) and len(spec.tasks()) == 10 * 305


@pytest.mark.slow
def test_family_sweep_runs():
    spec = parse_sweep_spec("[sweep]\nfamily = 1\nfamilies = ['rhp_zero']\n")
    res = run_sweep(spec, workers=1, progress=False)
    assert len(res.rows) == COUNTS["rhp_zero"]
    assert [r["plant"] for r in res.rows] == [f"rhp_zero-{i:02d}" for i in range(1, 31)]
    assert res.summary["done"] > 0
