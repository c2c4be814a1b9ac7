from __future__ import annotations

import pytest

from training import PRESETS, TrainConfig, TrainingError, load_config, save_config


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_config_round_trips_through_its_file(tmp_path, suffix):
    config = load_config("small").replace(dataset="/data/D", split="subjects", weights_path="/w/vgg16.pth")
    path = tmp_path / f"config{suffix}"
    save_config(config, path)
    assert load_config(path) == config


def test_presets_differ_where_they_should():
    paper, small = load_config("paper"), load_config("small")
    assert set(PRESETS) == {"paper", "small", "demo"}
    demo = load_config("demo")  # the small network on fewer frames, for `make demo`
    assert (demo.input_px, demo.width_multiplier) == (small.input_px, small.width_multiplier)
    assert demo.frame_stride > small.frame_stride and demo.threads == 1
    assert (paper.input_px, paper.width_multiplier, paper.pool_px, paper.hidden) == (224, 1.0, 7, 4096)
    assert small.input_px == 64 and small.width_multiplier < 1
    assert load_config(None) == TrainConfig()


def test_unknown_key_names_the_file_and_the_key(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("epochs: 3\nlearning_rate: 0.1\n")
    with pytest.raises(TrainingError, match=r"c\.yaml: unknown setting 'learning_rate'"):
        load_config(path)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("epochs: three\n", "epochs must be an integer"),
        ("amp: 1\n", "amp must be true or false"),
        ("epochs: 0\n", "epochs=0 must be >= 1"),
        ("device: tpu\n", "device='tpu' must be cpu, cuda or auto"),
        ("- a\n- b\n", "expected a mapping"),
        ("epochs: [\n", "not valid YAML"),
    ],
)
def test_bad_settings_are_named(tmp_path, text, match):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(TrainingError, match=match):
        load_config(path)


def test_missing_file_is_an_error(tmp_path):
    with pytest.raises(TrainingError, match="no such config file"):
        load_config(tmp_path / "nope.yaml")
