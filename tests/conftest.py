"""Shared test fixtures: the reference parity fixtures' folder, small synthetic datasets."""
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _find_reference() -> Path:
    """A ``shared/fixtures/reference`` folder beside (or inside) the repository, where an independent set of
    the same layout may be put, else the copy in ``tests/fixtures/reference`` (its PROVENANCE.md)."""
    for base in (REPO.parent / "shared", REPO / "shared"):
        ref = base / "fixtures" / "reference"
        if ref.is_dir():
            return ref
    return REPO / "tests" / "fixtures" / "reference"


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    return _find_reference()


@pytest.fixture(scope="session")
def duck_dataset(tmp_path_factory):
    """(folder with linemod/ and bop/, the LINEMOD-layout camera K) of 3 train + 2 test synthetic 160×120 frames
    (the SIZE of test_check.py and test_errors.py)."""
    import numpy as np

    from singleshot6d.data.synthesize import synthesize

    out = tmp_path_factory.mktemp("synthetic")
    manifest = synthesize(out, objects=("duck",), num_train=3, num_test=2, image_size=(160, 120), progress=False)
    return out, np.array(manifest["K"])


@pytest.fixture
def duck_dataset_copy(duck_dataset, tmp_path):
    """A private copy of :func:`duck_dataset` that a test may corrupt."""
    import shutil

    src, K = duck_dataset
    shutil.copytree(src, tmp_path / "data")
    return tmp_path / "data", K


@pytest.fixture(scope="module")
def torch_one_thread():
    """Tiny networks run far faster on one thread than on two busy cores (and deterministically);
    a module uses it with ``pytestmark = pytest.mark.usefixtures("torch_one_thread")``."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def small_duck_set(root, num_train: int, num_test: int, size=(160, 120)) -> dict:
    """A synthetic set of the built-in duck at ``size`` under ``root``: ``root``, ``images`` (the LINEMOD
    layout's JPEGImages), ``camera`` (its BOP camera.json) and the sorted image ``files``."""
    from singleshot6d.data.synthesize import synthesize

    synthesize(root, objects=["duck"], num_train=num_train, num_test=num_test, image_size=size, progress=False)
    images = root / "linemod" / "duck" / "JPEGImages"
    return {"root": root, "images": images, "camera": root / "bop" / "camera.json",
            "files": sorted(images.glob("*.jpg"))}


def spread_batchnorm_statistics(net, seed: int = 1):
    """Set every BatchNorm running variance to U(0.5, 2) and mean to U(−0.1, 0.1) (in module order,
    from ``seed``), so that folding and int8 activation ranges matter; returns ``net``."""
    import torch

    g = torch.Generator().manual_seed(seed)
    for bn in net.modules():
        if isinstance(bn, torch.nn.BatchNorm2d):
            bn.running_var.copy_(torch.rand(bn.num_features, generator=g) * 1.5 + 0.5)
            bn.running_mean.copy_(torch.rand(bn.num_features, generator=g) * 0.2 - 0.1)
    return net
