"""scripts/measure_spread.py: paired differences to the base run by run, the training seeds' range, bad names."""

from __future__ import annotations

import importlib.util
import os

import pytest

SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts", "measure_spread.py")


@pytest.fixture(scope="module")
def spread():
    spec = importlib.util.spec_from_file_location("measure_spread", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _fig(spread, value: float, pdms: float) -> dict:
    return {key: value for key, _ in spread.FIGURES} | {"pdms": pdms}


def test_paired_deltas_pair_each_variant_with_the_base_of_the_same_run(spread):
    rows = {
        ("w0t0", "base"): _fig(spread, 0.5, 0.90),
        ("w0t1", "base"): _fig(spread, 0.7, 0.80),
        ("w0t0", "wide"): _fig(spread, 0.6, 0.90),
        ("w0t1", "wide"): _fig(spread, 0.9, 0.70),
        ("w1t0", "wide"): _fig(spread, 0.0, 0.00),  # no base run of w1t0: left out of the pairs
    }
    deltas = spread.paired_deltas(rows)
    auroc = deltas["wide"]["auroc"]
    assert auroc["runs"] == 2 and auroc["mean"] == pytest.approx(0.15)
    assert auroc["std"] == pytest.approx(0.0707, abs=1e-4)
    assert (auroc["up"], auroc["same"], auroc["down"]) == (2, 0, 0)
    pdms = deltas["wide"]["pdms"]
    assert pdms["mean"] == pytest.approx(-0.05) and (pdms["up"], pdms["same"], pdms["down"]) == (0, 1, 1)
    assert "base" not in deltas


def test_seed_spread_is_the_range_over_training_seeds_per_world(spread):
    rows = {
        ("w0t0", "base"): _fig(spread, 0.5, 0.94),
        ("w0t1", "base"): _fig(spread, 0.6, 0.81),
        ("w0t2", "base"): _fig(spread, 0.4, 0.85),
        ("w1t0", "base"): _fig(spread, 0.5, 0.84),  # one seed: no range
        ("w0t0", "wide"): _fig(spread, 0.9, 0.10),
    }
    ranges = spread.seed_spread(rows)
    assert set(ranges) == {"w0"}
    assert ranges["w0"]["pdms"] == pytest.approx(0.13) and ranges["w0"]["auroc"] == pytest.approx(0.2)
    table = spread.markdown(rows, {})
    assert "| w0t1 | base |" in table and "wide" in table and "world 0" in table


def test_variant_names_are_checked(spread):
    assert spread.parse_named([["wide", "a=1", "b=2"]], "--variant") == {"wide": ["a=1", "b=2"]}
    for bad in ([["a=1"]], [["wide"]], [["base", "a=1"]], [["x", "a=1"], ["x", "b=2"]]):
        with pytest.raises(SystemExit, match="--variant"):
            spread.parse_named(bad, "--variant")


def test_a_baseline_pairs_on_the_driving_figures_only(spread):
    baseline = spread.figures({"metrics": {"collision": 0.04, "off_road": 0.14, "proxy": {"pdms": 0.8, "epdms": 0.7}}})
    assert baseline["collision"] == 0.04 and baseline["pdms"] == 0.8
    rows = {("w0t0", "base"): _fig(spread, 0.5, 0.90), ("w0t0", "transfuser_style"): baseline}
    deltas = spread.paired_deltas(rows)["transfuser_style"]
    assert set(deltas) == {"collision", "off_road", "pdms", "epdms"}  # no world model: no AUROC / Spearman pair
    assert deltas["pdms"]["mean"] == pytest.approx(-0.1) and deltas["off_road"]["mean"] == pytest.approx(-0.36)
    table = spread.markdown(rows, {})
    assert "| w0t0 | transfuser_style | - | - | 0.040 | 0.140 | 0.800 | 0.700 | - |" in table
    assert "nan" not in table
