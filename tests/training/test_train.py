from __future__ import annotations

import json

import pytest
import torch

from training import TrainingError, make_loader, train_model
from training.checkpoint import load_checkpoint
from training.data import Normalisation
from training.train import CHECKPOINT


def test_loader_batches_carry_inputs_targets_and_keys(source, tiny_config):
    norm = Normalisation.from_labels(source.labels("train"))
    batch = next(iter(make_loader(source, "train", tiny_config, norm, shuffle=True, epoch=0)))
    n = tiny_config.batch_size
    assert batch["image"].shape == (n, 3, 32, 32) and batch["image"].dtype == torch.float32
    assert batch["aux"].shape == (n, 2) and batch["target"].shape == (n, 5) and batch["spot"].shape == (n, 5)
    assert len(batch["take_id"]) == n and batch["frame_index"].shape == (n,)
    # standardised targets decode back to the truth
    assert torch.allclose(
        torch.from_numpy(norm.decode_targets(batch["target"].double().numpy())), batch["truth"], atol=1e-4
    )


def test_shuffle_depends_on_seed_and_epoch_only(source, tiny_config):
    norm = Normalisation.from_labels(source.labels("train"))

    def order(epoch, workers):
        cfg = tiny_config.replace(num_workers=workers)
        loader = make_loader(source, "train", cfg, norm, shuffle=True, epoch=epoch, frame_stride=1)
        return sorted(
            (v, f, e) for b in loader for v, f, e in zip(b["video_id"], b["frame_index"].tolist(), b["eye"])
        )

    def sequence(epoch):
        loader = make_loader(source, "train", tiny_config, norm, shuffle=True, epoch=epoch)
        return [(v, f) for batch in loader for v, f in zip(batch["video_id"], batch["frame_index"].tolist())]

    assert sequence(0) == sequence(0)
    assert sequence(0) != sequence(1)
    # workers deal the rows out without losing or repeating any
    assert order(0, 0) == order(0, 2)


def test_training_lowers_the_loss_and_writes_a_weights_only_checkpoint(tmp_path, source, tiny_config):
    result = train_model(tiny_config.replace(epochs=3), tmp_path / "run", source=source)
    assert [h["epoch"] for h in result.history] == [1, 2, 3]
    assert result.history[-1]["loss"] < result.history[0]["loss"]
    state = torch.load(tmp_path / "run" / CHECKPOINT, weights_only=True)
    assert state["epoch"] == 3 and state["config"]["epochs"] == 3
    assert set(state) >= {"model", "optimizer", "scheduler", "rng", "config", "normalisation", "baselines"}
    assert (tmp_path / "run" / "config.yaml").is_file()
    assert json.loads((tmp_path / "run" / "history.json").read_text())[-1]["epoch"] == 3


def test_resumed_run_is_bit_identical_to_an_uninterrupted_one(tmp_path, source, tiny_config):
    config = tiny_config.replace(epochs=3, dropout=0.3)  # dropout: the RNG state must travel too
    train_model(config, tmp_path / "straight", source=source)
    first = train_model(config, tmp_path / "resumed", source=source, stop_after_epoch=1)
    assert first.epochs_done == 1
    assert load_checkpoint(tmp_path / "resumed" / CHECKPOINT)["epoch"] == 1
    second = train_model(config, tmp_path / "resumed", source=source, resume=True)
    assert second.epochs_done == 3
    a = load_checkpoint(tmp_path / "straight" / CHECKPOINT)
    b = load_checkpoint(tmp_path / "resumed" / CHECKPOINT)
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert [h["loss"] for h in a["history"]] == [h["loss"] for h in b["history"]]
    for group_a, group_b in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert all(torch.equal(group_a[k], group_b[k]) for k in group_a)


def test_a_run_is_not_overwritten_and_resumes_only_unchanged(tmp_path, source, tiny_config):
    config = tiny_config.replace(epochs=1)
    train_model(config, tmp_path / "run", source=source)
    with pytest.raises(TrainingError, match="already holds a run"):
        train_model(config, tmp_path / "run", source=source)
    with pytest.raises(TrainingError, match=r"cannot resume with different settings \['lr'\]"):
        train_model(config.replace(lr=0.5), tmp_path / "run", source=source, resume=True)
    with pytest.raises(TrainingError, match="checkpoint not found"):
        train_model(config, tmp_path / "none", source=source, resume=True)
    # more epochs on resume: the run goes on
    assert (
        train_model(config.replace(epochs=2), tmp_path / "run", source=source, resume=True).epochs_done == 2
    )


def test_cuda_is_refused_where_there_is_none(tmp_path, source, tiny_config):
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    with pytest.raises(TrainingError, match="no CUDA device"):
        train_model(tiny_config.replace(device="cuda"), tmp_path / "run", source=source)


class _CrashingSource:
    """The synthetic source, except that epoch ``crash_epoch`` breaks off after a few rows (a killed job)."""

    def __init__(self, inner, crash_epoch):
        self.inner, self.crash_epoch, self.name = inner, crash_epoch, inner.name
        self.pose_region = None

    def labels(self, side, *columns):
        return self.inner.labels(side, *columns)

    def stream(self, side, *, shuffle, seed, epoch=0):
        rows = self.inner.stream(side, shuffle=shuffle, seed=seed, epoch=epoch)
        if epoch != self.crash_epoch:
            return rows

        def broken():
            for i, row in enumerate(rows):
                if i == 50:
                    raise KeyboardInterrupt
                yield row

        return broken()


def test_a_run_killed_mid_epoch_resumes_to_the_same_result(tmp_path, source, tiny_config):
    config = tiny_config.replace(epochs=2)
    train_model(config, tmp_path / "straight", source=source)
    with pytest.raises(KeyboardInterrupt):
        train_model(config, tmp_path / "killed", source=_CrashingSource(source, crash_epoch=1))
    assert load_checkpoint(tmp_path / "killed" / CHECKPOINT)["epoch"] == 1  # the finished epoch survived
    train_model(config, tmp_path / "killed", source=source, resume=True)
    a = load_checkpoint(tmp_path / "straight" / CHECKPOINT)["model"]
    b = load_checkpoint(tmp_path / "killed" / CHECKPOINT)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_precision_is_float32_on_cpu(tiny_config):
    from training.train import Precision

    p = Precision.for_device(torch.device("cpu"), tiny_config.replace(amp=True, channels_last=True))
    assert p.amp_dtype is None and not p.channels_last


@pytest.mark.gpu
def test_cuda_training_with_mixed_precision_and_channels_last(tmp_path, source, tiny_config):
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    from training import evaluate_run

    result = train_model(tiny_config.replace(device="cuda", epochs=2), tmp_path / "run", source=source)
    assert result.history[-1]["loss"] < result.history[0]["loss"]
    ev = evaluate_run(tmp_path / "run", source=source, device="cuda")
    assert ev.metrics["models"]["vgg16"]["overall"]["n_frames"] == source.labels("test").num_rows
