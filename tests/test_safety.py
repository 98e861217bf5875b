"""Atomic checkpoint writing and the non-finite loss guard (singleshot6d.training.safety)."""
from __future__ import annotations

import functools
import logging
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import lightning as L
import pytest
import torch

from singleshot6d.training.module import PoseModule
from singleshot6d.training.safety import AtomicCheckpointIO, NonFiniteLossError, NonFiniteLossGuard, atomic_torch_save

from test_reliability import _run_until_killed

# A child process that saves version 2 over version 1 and stalls at a chosen point of the write
# (after half the bytes, or after all bytes but before the rename), so that the test can SIGKILL it
# there deterministically. ``writer`` picks the save function under test.
_CHILD = textwrap.dedent(
    """
    import io, os, sys, time
    from pathlib import Path
    import torch
    from singleshot6d.training.safety import AtomicCheckpointIO

    path, writer, stall, marker = sys.argv[1:5]
    real_save = torch.save

    def stalling_save(obj, f, *args, **kwargs):
        buf = io.BytesIO()
        real_save(obj, buf, *args, **kwargs)
        data = buf.getvalue()
        if stall == "mid-write":
            f.write(data[: len(data) // 2])
            f.flush()
            Path(marker).touch()
            time.sleep(600)
        f.write(data)

    real_fsync = os.fsync

    def stalling_fsync(fd):
        real_fsync(fd)
        if stall == "before-rename":
            Path(marker).touch()
            time.sleep(600)

    torch.save = stalling_save
    os.fsync = stalling_fsync
    checkpoint = {"version": 2, "weights": torch.full((100_000,), 2.0)}
    if writer == "atomic":
        AtomicCheckpointIO().save_checkpoint(checkpoint, path)
    else:  # the naive way, to show that the test detects a truncated file
        with open(path, "wb") as f:
            torch.save(checkpoint, f)
    """
)


def _kill_during_save(tmp_path: Path, writer: str, stall: str) -> Path:
    path = tmp_path / "last.ckpt"
    torch.save({"version": 1, "weights": torch.full((100_000,), 1.0)}, path)
    marker = tmp_path / "stalled"
    _run_until_killed(["-c", _CHILD, str(path), writer, stall, str(marker)], marker, tmp_path / "child.log",
                      "the stall point", timeout=60)
    return path


@pytest.mark.parametrize("stall", ["mid-write", "before-rename"])
def test_sigkill_during_atomic_save_keeps_old_checkpoint(tmp_path, stall):
    path = _kill_during_save(tmp_path, "atomic", stall)
    loaded = torch.load(path, weights_only=True)
    assert loaded["version"] == 1
    assert torch.equal(loaded["weights"], torch.full((100_000,), 1.0))


def test_sigkill_during_naive_save_truncates(tmp_path):
    """Control: the same kill during a plain in-place torch.save leaves an unreadable file."""
    path = _kill_during_save(tmp_path, "naive", "mid-write")
    with pytest.raises(Exception):
        torch.load(path, weights_only=True)


def test_atomic_save_replaces_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "x.ckpt"
    atomic_torch_save({"a": 1}, path)
    atomic_torch_save({"a": 2}, path)
    assert torch.load(path, weights_only=True) == {"a": 2}
    assert sorted(p.name for p in path.parent.iterdir()) == ["x.ckpt"]


def test_failed_atomic_save_keeps_old_file_and_cleans_up(tmp_path):
    path = tmp_path / "x.ckpt"
    atomic_torch_save({"a": 1}, path)
    with pytest.raises(Exception):
        atomic_torch_save({"bad": lambda: None}, path)  # a lambda cannot be pickled
    assert torch.load(path, weights_only=True) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.ckpt"]


def test_checkpoint_io_rejects_remote_paths_and_storage_options(tmp_path):
    io = AtomicCheckpointIO()
    with pytest.raises(ValueError, match="local files"):
        io.save_checkpoint({}, "s3://bucket/last.ckpt")
    with pytest.raises(TypeError, match="storage_options"):
        io.save_checkpoint({}, tmp_path / "a.ckpt", storage_options={"x": 1})


# ---------------------------------------------------------------------------------------------------
# NonFiniteLossGuard


def test_guard_passes_finite_and_skips_non_finite(caplog):
    guard = NonFiniteLossGuard(max_consecutive=3)
    with caplog.at_level(logging.WARNING, logger="singleshot6d.training.safety"):
        assert guard.check(torch.tensor(1.5), step=0) is False
        assert guard.check(torch.tensor(float("nan")), step=1) is True
        assert guard.check(float("inf"), step=2) is True
        assert guard.check(torch.tensor(0.3), step=3) is False  # a finite loss resets the run
        assert guard.check(torch.tensor(float("-inf")), step=4) is True
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 3  # one per skipped step
    assert "step 1" in warnings[0] and "nan" in warnings[0]
    assert guard.skipped_total == 3 and guard.consecutive == 1


def test_guard_raises_after_max_consecutive_naming_remedies():
    guard = NonFiniteLossGuard(max_consecutive=3)
    assert guard.check(torch.tensor(float("nan")), step=10)
    assert guard.check(torch.tensor(float("nan")), step=11)
    with pytest.raises(NonFiniteLossError) as info:
        guard.check(torch.tensor(float("nan")), step=12)
    message = str(info.value)
    assert isinstance(info.value, RuntimeError)
    for hint in ("step 12", "3 non-finite losses in a row", "learning rate", "singleshot6d.data.check", "precision"):
        assert hint in message


def test_guard_follows_other_ranks_and_validates_input():
    guard = NonFiniteLossGuard(max_consecutive=5)
    # finite here but not on another rank: every rank must skip the same step
    assert guard.check(torch.tensor(1.0), step=0, all_ranks=lambda finite: False) is True
    assert guard.check(torch.tensor(1.0), step=1, all_ranks=lambda finite: finite) is False
    with pytest.raises(ValueError, match="scalar"):
        guard.check(torch.ones(2), step=0)
    with pytest.raises(ValueError, match="max_consecutive"):
        NonFiniteLossGuard(max_consecutive=0)
    guard.check(float("nan"), step=2)
    restored = NonFiniteLossGuard(max_consecutive=5)
    restored.load_state_dict(guard.state_dict())
    assert (restored.consecutive, restored.skipped_total) == (1, 2)


class _NanOnce(L.LightningModule):
    """Linear regression whose loss is NaN at the listed global steps (on the listed ranks).

    Wired to the guard exactly as the PoseModule is: ``filter`` in training_step and
    ``drop_gradients_if_skipped`` before the optimizer step. SGD with momentum and weight decay, so
    that a zero-gradient step that was not really skipped would still move the parameters.
    """

    def __init__(self, nan_steps=(2,), nan_ranks=None, max_consecutive=3):
        super().__init__()
        self.layer = torch.nn.Linear(4, 1)
        self.guard = NonFiniteLossGuard(max_consecutive=max_consecutive)
        self.nan_steps = set(nan_steps)
        self.nan_ranks = nan_ranks
        self.dropped = []

    def training_step(self, batch, batch_idx):
        x, y = batch
        loss = torch.nn.functional.mse_loss(self.layer(x), y)
        if self.global_step in self.nan_steps and (self.nan_ranks is None or self.global_rank in self.nan_ranks):
            loss = loss * float("nan")
        return self.guard.filter(loss, self)

    def on_before_optimizer_step(self, optimizer):
        if self.guard.drop_gradients_if_skipped(self):
            self.dropped.append(self.global_step)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.05, momentum=0.9, weight_decay=0.01)


class _AssertUnchangedAt(L.Callback):
    """Fails the run if the parameters change during the given batch (or stay the same at others)."""

    def __init__(self, skipped_batch):
        self.skipped_batch = skipped_batch
        self.before = None

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.before = [p.detach().clone() for p in pl_module.parameters()]

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        same = all(torch.equal(b, p) for b, p in zip(self.before, pl_module.parameters()))
        assert same == (batch_idx == self.skipped_batch), f"batch {batch_idx}: unchanged={same}"


def _loader(n=32, batch_size=4):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(n, 4, generator=g)
    y = x.sum(dim=1, keepdim=True)
    return torch.utils.data.DataLoader(torch.utils.data.TensorDataset(x, y), batch_size=batch_size)


def _trainer(tmp_path, **kwargs):
    defaults = dict(
        default_root_dir=tmp_path, accelerator="cpu", logger=False, enable_progress_bar=False,
        enable_model_summary=False, enable_checkpointing=False,
    )
    defaults.update(kwargs)
    return L.Trainer(**defaults)


def test_guard_in_lightning_skips_the_step_and_training_continues(tmp_path, caplog):
    L.seed_everything(0)
    model = _NanOnce(nan_steps=(2,))
    with caplog.at_level(logging.WARNING, logger="singleshot6d.training.safety"):
        _trainer(tmp_path, max_epochs=1, callbacks=[_AssertUnchangedAt(2)]).fit(model, _loader())
    assert model.dropped == [2]
    assert model.guard.skipped_total == 1
    assert sum("non-finite training loss" in r.getMessage() for r in caplog.records) == 1
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_guard_in_lightning_stops_persistent_nan(tmp_path):
    model = _NanOnce(nan_steps=range(100), max_consecutive=3)
    with pytest.raises(NonFiniteLossError, match="3 non-finite losses in a row"):
        _trainer(tmp_path, max_epochs=1).fit(model, _loader())


def test_lightning_checkpoints_through_atomic_io(tmp_path):
    ckpt_dir = tmp_path / "ckpt"
    callback = L.pytorch.callbacks.ModelCheckpoint(dirpath=ckpt_dir, save_last=True, every_n_train_steps=2)
    trainer = _trainer(
        tmp_path, max_epochs=2, plugins=[AtomicCheckpointIO()], callbacks=[callback], enable_checkpointing=True
    )
    trainer.fit(_NanOnce(nan_steps=()), _loader())
    assert (ckpt_dir / "last.ckpt").is_file()
    assert not list(ckpt_dir.glob("*.tmp")) and not list(ckpt_dir.glob(".*"))
    resumed = _trainer(tmp_path, max_epochs=3, plugins=[AtomicCheckpointIO()])
    resumed.fit(_NanOnce(nan_steps=()), _loader(), ckpt_path=ckpt_dir / "last.ckpt")
    assert resumed.global_step == 3 * 8


_DDP_CHILD = textwrap.dedent(
    """
    import sys, torch, lightning as L
    sys.path.insert(0, sys.argv[2])
    from test_safety import _AssertUnchangedAt, _NanOnce, _loader
    L.seed_everything(0)
    model = _NanOnce(nan_steps=(1,), nan_ranks=(1,))  # NaN on rank 1 only
    trainer = L.Trainer(default_root_dir=sys.argv[1], accelerator="cpu", devices=2, strategy="ddp_spawn",
                        max_epochs=1, logger=False, enable_progress_bar=False, enable_checkpointing=False,
                        enable_model_summary=False, callbacks=[_AssertUnchangedAt(1)])
    trainer.fit(model, _loader())
    print("DONE", trainer.global_step, flush=True)
    """
)


@pytest.mark.slow
def test_guard_under_two_process_ddp_skips_on_every_rank(tmp_path):
    """A NaN on one rank makes both ranks skip the same update; the run neither hangs nor diverges."""
    env = dict(os.environ, PL_DISABLE_FORK="1")
    result = subprocess.run(
        [sys.executable, "-c", _DDP_CHILD, str(tmp_path), str(Path(__file__).parent)],
        capture_output=True, text=True, timeout=240, env=env,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "DONE" in result.stdout
    assert "non-finite training loss" in result.stderr  # each rank warned
    assert "finite here, non-finite on another process" in result.stderr


# ---------------------------------------------------------------------------------------------------
# A non-finite step leaves no trace on the real network (BatchNorm statistics included)

_SIDE = 64  # input side: a 2×2 grid at stride 32


def _pose_batches(bad_batch: int, n_batches: int = 3) -> list[dict]:
    """Batches of 2 images with one object each; ``bad_batch`` has inf pixels in its first image."""
    g = torch.Generator().manual_seed(0)
    batches = []
    for i in range(n_batches):
        image = torch.rand(2, 3, _SIDE, _SIDE, generator=g)
        if i == bad_batch:
            image[0, :, 10:20, 10:20] = float("inf")
        targets = torch.full((2, 1, 19), -1.0)
        targets[:, 0, 0] = 0
        targets[:, 0, 1:] = 0.4 + 0.2 * torch.rand(2, 18, generator=g)
        batches.append({"image": image, "targets": targets, "image_size": torch.tensor([[_SIDE, _SIDE]] * 2)})
    return batches


class _RankDataPoseModule(PoseModule):
    """The PoseModule with its own training batches: inf pixels in batch 1 of rank ``bad_rank``."""

    bad_rank = 1

    def train_dataloader(self):
        bad = 1 if self.global_rank == self.bad_rank else -1
        return torch.utils.data.DataLoader(_pose_batches(bad_batch=bad), batch_size=None)


def _pose_module(cls=PoseModule):
    return cls(
        objects=[{"name": "duck"}], net={"width": 0.125}, loss={}, max_nonfinite_steps=3,
        # momentum and weight decay: a zero-gradient update that was not really dropped would still move things
        optimizer=functools.partial(torch.optim.SGD, lr=0.01, momentum=0.9, weight_decay=5e-4),
    )


def _state(module, trainer) -> dict[str, torch.Tensor]:
    """Every parameter, every buffer and the whole optimizer state, cloned, by name."""
    out = {f"param {k}": v.detach().clone() for k, v in module.named_parameters()}
    out |= {f"buffer {k}": v.detach().clone() for k, v in module.named_buffers()}
    for i, st in trainer.optimizers[0].state_dict()["state"].items():
        out |= {f"optimizer {i} {k}": torch.as_tensor(v).clone() for k, v in st.items()}
    return out


class _RecordStates(L.Callback):
    def __init__(self):
        self.before, self.after = [], []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.before.append(_state(pl_module, trainer))

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.after.append(_state(pl_module, trainer))


class _CheckSkippedStep(_RecordStates):
    """At the end of the run, on every rank: batch ``skipped`` changed nothing, the last left all finite."""

    def __init__(self, skipped):
        super().__init__()
        self.skipped = skipped

    def on_train_end(self, trainer, pl_module):
        before, after = self.before[self.skipped], self.after[self.skipped]
        changed = [k for k in before if not torch.equal(before[k], after[k])]
        assert changed == [], f"rank {trainer.global_rank}: the skipped step changed {changed[:5]}"
        assert all(torch.isfinite(v).all() for v in self.after[-1].values())
        print("RANK OK", trainer.global_rank, pl_module.loss_guard.skipped_total, flush=True)


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])
def test_non_finite_batch_changes_no_weight_buffer_or_optimizer_state(tmp_path, caplog, precision):
    L.seed_everything(0)
    module = _pose_module()
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in module.modules()) > 10
    batches = _pose_batches(bad_batch=1)
    # the control: the inf batch's forward pass alone writes NaN/inf into the BatchNorm statistics
    probe = _pose_module().train()
    probe(batches[1]["image"])
    assert not all(torch.isfinite(b).all() for b in probe.buffers() if b.is_floating_point())

    record = _RecordStates()
    with caplog.at_level(logging.WARNING, logger="singleshot6d.training.safety"):
        _trainer(tmp_path, max_epochs=1, precision=precision, callbacks=[record]).fit(
            module, torch.utils.data.DataLoader(batches, batch_size=None)
        )
    assert len(record.after) == 3
    bad_before, bad_after = record.before[1], record.after[1]
    assert bad_before.keys() == bad_after.keys()
    assert any(k.startswith("optimizer") for k in bad_before)  # the first step made momentum buffers
    assert any("running_var" in k for k in bad_before) and any("num_batches_tracked" in k for k in bad_before)
    changed = [k for k in bad_before if not torch.equal(bad_before[k], bad_after[k])]
    assert changed == [], f"the skipped step changed {changed[:5]} ({len(changed)} tensors)"
    # the finite steps around it do train (parameters, momentum and statistics all move)
    for i in (0, 2):
        moved = {k.split()[0] for k in record.before[i] if not torch.equal(record.before[i][k], record.after[i][k])}
        assert moved == {"param", "buffer", "optimizer"} if i else moved >= {"param", "buffer"}
    assert all(torch.isfinite(v).all() for v in record.after[2].values())
    assert module.loss_guard.skipped_total == 1 and module.loss_guard.consecutive == 0
    assert sum("non-finite training loss" in r.getMessage() for r in caplog.records) == 1
    # and the network in eval mode still gives finite outputs: validation would not be all NaN
    with torch.no_grad():
        assert torch.isfinite(module.eval()(batches[0]["image"])).all()


def test_guard_restores_buffers_when_only_the_statistics_overflow():
    """A finite loss and finite outputs, but a batch variance that overflows float32 to inf in
    running_var: the step is skipped and the statistics are put back."""
    net = torch.nn.Sequential(torch.nn.Linear(1, 1), torch.nn.BatchNorm1d(1))
    with torch.no_grad():
        net[0].weight.fill_(1.0), net[0].bias.zero_()
    guard = NonFiniteLossGuard(max_consecutive=3)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    guard.snapshot(net)
    out = net(torch.tensor([[1e20], [-1e20]]))
    loss = out.square().mean()
    assert torch.isfinite(loss) and torch.isfinite(out).all() and torch.isinf(net[1].running_var).all()
    zero = guard.filter(loss, net, outputs=out)
    assert float(zero.detach()) == 0.0 and guard.skipped_total == 1
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    # a snapshot serves one step only: a later step without one restores nothing
    net(torch.randn(4, 1))
    after_good = {k: v.clone() for k, v in net.state_dict().items()}
    guard.filter(torch.tensor(float("nan")), net)
    assert all(torch.equal(after_good[k], v) for k, v in net.state_dict().items())


def test_guard_skips_non_finite_outputs_with_a_finite_loss(caplog):
    guard = NonFiniteLossGuard(max_consecutive=3)
    layer = torch.nn.Linear(2, 2)
    with caplog.at_level(logging.WARNING, logger="singleshot6d.training.safety"):
        loss = guard.filter(torch.tensor(0.5), layer, outputs={"a": torch.ones(2), "b": [torch.tensor([1.0, float("nan")])]})
    assert float(loss) == 0.0 and guard.consecutive == 1
    assert "loss 0.5 but the network outputs are not finite" in caplog.records[-1].getMessage()
    assert guard.filter(torch.tensor(0.5), layer, outputs=torch.ones(3)).item() == 0.5  # finite: passed through


_DDP_POSE_CHILD = textwrap.dedent(
    """
    import sys, torch, lightning as L
    sys.path.insert(0, sys.argv[2])
    from test_safety import _CheckSkippedStep, _RankDataPoseModule, _pose_module

    L.seed_everything(0)
    module = _pose_module(_RankDataPoseModule)  # inf pixels in batch 1 of rank 1 only
    trainer = L.Trainer(default_root_dir=sys.argv[1], accelerator="cpu", devices=2, strategy="ddp_spawn",
                        max_epochs=1, logger=False, enable_progress_bar=False, enable_checkpointing=False,
                        enable_model_summary=False, use_distributed_sampler=False, callbacks=[_CheckSkippedStep(1)])
    trainer.fit(module)
    print("DONE", flush=True)
    """
)


@pytest.mark.slow
def test_real_network_under_two_process_ddp_skips_without_trace_on_every_rank(tmp_path):
    """inf pixels on rank 1 only: both ranks skip that step and neither keeps anything of it
    (rank 0's own statistics of its finite batch are put back too, so the ranks stay in step)."""
    env = dict(os.environ, PL_DISABLE_FORK="1", OMP_NUM_THREADS="1")
    result = subprocess.run(
        [sys.executable, "-c", _DDP_POSE_CHILD, str(tmp_path), str(Path(__file__).parent)],
        capture_output=True, text=True, timeout=300, env=env,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.count("RANK OK") == 2 and "DONE" in result.stdout  # each rank's checks passed
    assert "finite here, non-finite on another process" in result.stderr


class _InfGradientAt(_NanOnce):
    """Finite loss at every step, but at the listed steps the backward pass "overflows": one weight's
    gradient is inf (what a float overflow in a backward pass leaves)."""

    def training_step(self, batch, batch_idx):
        x, y = batch
        return self.guard.filter(torch.nn.functional.mse_loss(self.layer(x), y), self)

    def on_after_backward(self):
        if self.global_step in self.nan_steps:
            self.layer.weight.grad[0, 0] = float("inf")


def test_guard_drops_an_update_whose_gradients_are_not_finite(tmp_path, caplog):
    L.seed_everything(0)
    model = _InfGradientAt(nan_steps=(2,))
    with caplog.at_level(logging.WARNING, logger="singleshot6d.training.safety"):
        _trainer(tmp_path, max_epochs=1, callbacks=[_AssertUnchangedAt(2)]).fit(model, _loader())
    assert model.dropped == [2] and model.guard.skipped_total == 1 and model.guard.consecutive == 0
    assert "finite loss but 1 of 2 gradient tensors are not finite" in caplog.text
    assert all(torch.isfinite(p).all() for p in model.parameters())
    stuck = _InfGradientAt(nan_steps=range(100), max_consecutive=3)
    with pytest.raises(NonFiniteLossError, match="3 non-finite losses in a row"):
        _trainer(tmp_path, max_epochs=1).fit(stuck, _loader())


def test_count_nonfinite_is_exact_for_nan_inf_and_overflowing_sums():
    from singleshot6d.training.safety import count_nonfinite

    big = torch.full((10,), 3e38)  # finite, but its float32 sum overflows: must not be counted
    tensors = [torch.randn(50), big, torch.randn(3, 4), torch.zeros(0)]
    assert count_nonfinite(tensors) == 0 and count_nonfinite([]) == 0
    tensors[0][7], tensors[2][1, 2] = float("nan"), -float("inf")
    assert count_nonfinite(tensors) == 2
    big[3] = float("inf")
    assert count_nonfinite(tensors) == 3
    assert count_nonfinite([torch.tensor([float("inf"), -float("inf")])]) == 1  # the sum is NaN, not inf
