"""train.bf16 = "auto": the precision chosen by measuring the machine (training/precision.py)."""

import pytest

from kinetween.config import apply_overrides, get_preset
from kinetween.errors import ConfigError
from kinetween.training.precision import SPEEDUP_NEEDED, choose_bf16


def test_bf16_is_chosen_only_where_it_is_clearly_faster():
    def timer(fp32_s, bf16_s):
        return lambda width, hidden, rows, device, bf16, repeats: bf16_s if bf16 else fp32_s

    assert choose_bf16(128, 512, 75, 64, timer=timer(1.0, 0.5)).bf16  # AMX-like: twice as fast
    assert not choose_bf16(128, 512, 75, 64, timer=timer(1.0, 4.0)).bf16  # emulated (AVX2): 4x slower
    assert not choose_bf16(128, 512, 75, 64, timer=timer(1.0, 1.0 / (SPEEDUP_NEEDED - 0.05))).bf16  # a noisy tie
    assert "4.00x slower" in str(choose_bf16(128, 512, 75, 64, timer=timer(1.0, 4.0)))


def test_the_measurement_runs_here_and_agrees_with_its_own_timings():
    choice = choose_bf16(32, 64, 8, 2, repeats=2)
    assert choice.fp32_s > 0 and choice.bf16_s > 0
    assert choice.bf16 == (choice.fp32_s / choice.bf16_s >= SPEEDUP_NEEDED)


def test_config_takes_auto_true_false_and_refuses_the_rest():
    assert get_preset("small").train.bf16 == "auto" and get_preset("paper").train.bf16 == "auto"
    assert get_preset("tiny").train.bf16 is False  # tests and CI: no measurement, exact reruns
    for text, value in (("auto", "auto"), ("AUTO", "auto"), ("true", True), ("off", False)):
        assert apply_overrides(get_preset("tiny"), [f"train.bf16={text}"]).train.bf16 == value
    with pytest.raises(ConfigError, match="train.bf16"):
        apply_overrides(get_preset("tiny"), ["train.bf16=maybe"])


def test_a_run_saves_the_precision_it_chose(sample_dataset, tmp_path, capsys):
    from conftest import tiny_config

    from kinetween.training.checkpoint import read_config
    from kinetween.training.loop import train

    train(tiny_config(2, eval_every=2, bf16="auto"), sample_dataset, tmp_path / "run", progress=True)
    saved = read_config(tmp_path / "run" / "last")["config"]["train"]["bf16"]
    assert isinstance(saved, bool)  # resolved: a resumed run trains in the same precision without measuring again
    assert "precision: " + ("bf16 autocast" if saved else "fp32") in capsys.readouterr().out
