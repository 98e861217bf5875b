"""The entry points: ``python train.py`` / ``eval.py`` / ``predict.py`` at the repository root and the
``singleshot6d`` console script (``singleshot6d train|eval|predict|export|check …``).

The configs ship inside the package (``singleshot6d/conf``), so both run from any folder. Importing
this module is cheap (Hydra and the config resolvers only): the tasks, Lightning and torch are imported
when a task runs, so ``--help``, ``--cfg`` and config errors come back quickly. A config error is one
line on stderr and exit status 1 (:mod:`singleshot6d.core.errors`); ``HYDRA_FULL_ERROR=1`` shows Hydra's
full traceback instead.
"""
from __future__ import annotations

import os
import sys
from typing import Any, Callable

import hydra
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import MissingMandatoryValue

import singleshot6d.core.resolvers  # noqa: F401 - registers the ${s6d.…:} resolvers before Hydra composes
from singleshot6d.core.errors import (CONF, check_input_paths, check_override_types, check_renamed,
                                      config_error_message, run_tool)

#: ``config_path`` of the Hydra apps: the packaged ``singleshot6d/conf`` (an absolute folder, so no
#: ``__init__.py`` is needed there).
CONF_DIR = str(CONF)


_OURS = "_SINGLESHOT6D_SET_HYDRA_FULL_ERROR"  # HYDRA_FULL_ERROR=1 set by run_app, not by the user


def _full_error() -> bool:
    """The user asked for full tracebacks (HYDRA_FULL_ERROR=1)."""
    return os.environ.get("HYDRA_FULL_ERROR") == "1" and not os.environ.get(_OURS)


def _checked(config_name: str, task: Callable[[DictConfig], Any]) -> Callable[[DictConfig], Any]:
    """The task, after a cheap check of the composed config (a ``???`` value not given, a renamed key,
    an interpolation that cannot resolve, a command-line value of the wrong type) and with its config errors reported as one line and exit
    status 1 from inside the job (before Hydra's "Error executing job" banner)."""
    def run(cfg: DictConfig) -> Any:
        try:
            missing = sorted(OmegaConf.missing_keys(cfg))
            if missing:
                raise MissingMandatoryValue(f"Missing mandatory value: {missing[0]}")
            check_renamed(cfg, sys.argv[1:])
            check_override_types(cfg, sys.argv[1:], config_name)
            return task(cfg)
        except Exception as error:  # noqa: BLE001 - re-raised unless it is a config error
            message = None if _full_error() else config_error_message(error, sys.argv[1:], config_name)
            if message is None:
                raise
            print(f"error: {message}", file=sys.stderr)
            sys.exit(1)
    run.__module__, run.__qualname__ = task.__module__, task.__qualname__
    return run


def _train_task(cfg: DictConfig) -> float | None:
    from singleshot6d.tasks.common import run_task  # a failed data check: one line per problem, exit 1
    from singleshot6d.tasks.train import train
    return run_task(train, cfg)


def _eval_task(cfg: DictConfig) -> float | None:
    from singleshot6d.tasks.common import run_task
    from singleshot6d.tasks.evaluate import evaluate
    return run_task(evaluate, cfg)


def _predict_task(cfg: DictConfig) -> dict:
    check_input_paths(cfg, ("input", "ckpt_path", "weights", "onnx", "camera"))  # before torch is imported
    from singleshot6d.predict.cli import run_predict
    return run_predict(cfg)


train_app = hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="train")(_checked("train", _train_task))
eval_app = hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="eval")(_checked("eval", _eval_task))
predict_app = hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="predict")(
    _checked("predict", _predict_task))


def app_help(config_name: str) -> str:
    """``--help``: the usage lines at the top of ``conf/<config_name>.yaml`` and the config groups with
    their options, read from the folder (Hydra's own help composes every group option: 10 s)."""
    head = []
    for line in (CONF / f"{config_name}.yaml").read_text().splitlines():
        if not line.startswith("#"):
            break
        head.append(line[1:].strip())
    groups = sorted(p.relative_to(CONF).as_posix() for p in [*CONF.glob("*/"), *CONF.glob("*/*/")]
                    if p.is_dir() and p.parts[len(CONF.parts)] != "hydra" and not p.name.startswith("_"))
    lines = [*head, "", f"Config groups (group=option) of {CONF}:"]
    for group in groups:
        options = sorted(f.stem for f in (CONF / group).glob("*.yaml"))
        lines.append(f"  {group}: {', '.join(options)}")
    lines += ["", "Any key: key=value (e.g. trainer.max_epochs=2); --cfg job prints the composed config;",
              "-m runs a sweep (comma-separated values); --hydra-help: Hydra's own options."]
    return "\n".join(lines)


def run_app(app: Callable[[], Any], config_name: str) -> Any:
    """Run a Hydra app; a config error (a key or option that does not exist, a missing value, a bad
    override) becomes one line on stderr, with the nearest valid key or option, and exit status 1."""
    if any(a in ("-h", "--help") for a in sys.argv[1:]):
        print(app_help(config_name))
        return None
    if _full_error():
        return app()
    os.environ["HYDRA_FULL_ERROR"] = "1"  # errors reach this frame instead of Hydra's printer
    os.environ[_OURS] = "1"
    try:
        return app()
    except Exception as error:  # noqa: BLE001 - only the recognised ones are reported, the rest re-raised
        message = config_error_message(error, sys.argv[1:], config_name)
        if message is None:
            raise
        print(f"error: {message}", file=sys.stderr)
        sys.exit(1)
    finally:
        os.environ.pop("HYDRA_FULL_ERROR", None)
        os.environ.pop(_OURS, None)


def train_main() -> Any:
    return run_app(train_app, "train")


def eval_main() -> Any:
    return run_app(eval_app, "eval")


def predict_main() -> Any:
    return run_app(predict_app, "predict")


def _export_main() -> Any:
    from singleshot6d.predict.export import main
    return run_tool(lambda: main(sys.argv[1:]))


def _check_main() -> Any:
    from singleshot6d.data.check import main
    return run_tool(lambda: main(sys.argv[1:]))


def _board_main() -> Any:
    from singleshot6d.capture.board import main
    return run_tool(lambda: main(sys.argv[1:]))


def _label_main() -> Any:
    from singleshot6d.capture.label import main
    return run_tool(lambda: main(sys.argv[1:]))


COMMANDS: dict[str, tuple[Callable[[], Any], str]] = {
    "train": (train_main, "train a model (= python train.py; Hydra overrides, -m for sweeps)"),
    "eval": (eval_main, "evaluate a checkpoint or darknet weights (= python eval.py)"),
    "predict": (predict_main, "poses on images, a video or a webcam (= python predict.py)"),
    "export": (_export_main, "a checkpoint to ONNX (= python -m singleshot6d.predict.export)"),
    "check": (_check_main, "check a dataset folder (= python -m singleshot6d.data.check)"),
    "board": (_board_main, "a ChArUco board to print, the object's footprint on it (= python -m singleshot6d.capture.board)"),
    "label": (_label_main, "6D labels from photos of the object on the board (= python -m singleshot6d.capture.label)"),
}


def main(argv: list[str] | None = None) -> int:
    """``singleshot6d COMMAND [arguments]``: the arguments go to the command as to its script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        lines = ["usage: singleshot6d COMMAND [arguments]   (COMMAND --help for its options)", "", "commands:"]
        lines += [f"  {name:<8} {text}" for name, (_, text) in COMMANDS.items()]
        if argv and argv[0] not in ("-h", "--help"):
            print("\n".join(lines), file=sys.stderr)
            print(f"error: unknown command {argv[0]!r}", file=sys.stderr)
            return 2
        print("\n".join(lines))
        return 0
    command, rest = argv[0], argv[1:]
    sys.argv = [sys.argv[0], *rest]
    result = COMMANDS[command][0]()
    return result if command in ("check", "label") and isinstance(result, int) else 0


if __name__ == "__main__":
    sys.exit(main())
