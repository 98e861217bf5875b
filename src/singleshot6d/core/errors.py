"""Config errors as one readable line: what is wrong and what to do, with the nearest valid key or
option (difflib). :func:`config_error_message` is what :func:`singleshot6d.cli.run_app` prints.

Light on purpose (Hydra and omegaconf only): the entry points import it before any task.
"""
from __future__ import annotations

import difflib
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Callable, Collection, Iterator

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

#: The packaged configs (singleshot6d/conf).
CONF = Path(__file__).resolve().parents[1] / "conf"

_AUGMENT_KEYS = ("background_dir", "background_prob", "hue", "saturation", "exposure", "scale_jitter",
                 "translate_jitter", "paste_max", "max_overlap")
_LOADER_KEYS = ("batch_size", "num_workers", "pin_memory")
_SYNTHETIC_KEYS = ("num_train", "num_test", "seed", "multi_object", "meshes", "mesh_scale", "image_size",
                   "backgrounds", "pose")

#: Renamed config keys, old dotted key → new. The one table behind the command-line overrides
#: (:func:`config_error_message`), the keys of a composed config (:func:`check_renamed`) and the
#: hyper-parameters of older checkpoints (:func:`singleshot6d.model.checkpoint.migrate_data_hparams`).
RENAMED_KEYS: dict[str, str] = {
    "data.image_size": "data.input_size",
    "data.augment": "data.augment.enabled",  # the on/off flag; data.augment is its group now
    **{f"data.{key}": f"data.augment.{key}" for key in _AUGMENT_KEYS},
    **{f"data.{key}": f"data.loader.{key}" for key in _LOADER_KEYS},
    **{f"data.synthetic_{key}": f"data.synthetic.{key}" for key in _SYNTHETIC_KEYS},
}


class ConfigError(ValueError):
    """A config key or value that cannot be used (a renamed key, an unknown key of a settings group):
    reported as one line, without a traceback."""


def renamed_key(key: str, value: Any = None) -> str | None:
    """The new name of the dotted ``key`` under :data:`RENAMED_KEYS` (a key below a renamed one
    follows it), or None. A key whose new name lies below it (``data.augment`` →
    ``data.augment.enabled``) names a group now: renamed only when its ``value`` is not a mapping."""
    for old, new in RENAMED_KEYS.items():
        now_group = new.startswith(old + ".")
        if key == old and not (now_group and isinstance(value, Mapping)):
            return new
        if key.startswith(old + ".") and not now_group:
            return new + key[len(old):]
    return None


def renamed_message(key: str, new: str, typed: str | None = None) -> str:
    """``KEY was renamed to NEW``, with the override ``typed`` as it is written now when given."""
    hint = f": write {typed.lstrip('+').replace(key, new, 1)}" if typed else ""
    return f"{key} was renamed to {new}{hint}"


def check_renamed(cfg: DictConfig, argv: list[str] = ()) -> None:
    """Raise :class:`ConfigError` for a key of :data:`RENAMED_KEYS` in a composed config (a config file
    written before the rename, or ``+key=…`` on the command line ``argv``), naming the new key."""
    missing = object()
    for old in RENAMED_KEYS:
        value = OmegaConf.select(cfg, old, default=missing, throw_on_resolution_failure=False)
        if value is missing or not renamed_key(old, value):
            continue
        for key, item in _override_keys(argv):
            if key == old or key.startswith(old + "."):
                raise ConfigError(renamed_message(key, renamed_key(key, value if key == old else None), item))
        raise ConfigError(f"{renamed_message(old, renamed_key(old, value))} (a key of the config file)")


def _wrong_type(default: Any, value: Any) -> str | None:
    """What a key whose config file value is ``default`` takes, when ``value`` does not fit it; else None."""
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "true or false"
    if isinstance(default, int):
        fits = isinstance(value, int) and not isinstance(value, bool) or isinstance(value, float) and value.is_integer()
        return None if fits else "an integer"
    if isinstance(default, float):
        return None if isinstance(value, (int, float)) and not isinstance(value, bool) else "a number"
    return None


def check_override_types(cfg: DictConfig, argv: list[str], config_name: str) -> None:
    """Raise :class:`ConfigError` for a command-line ``key=value`` whose value has another type than the
    key's value in the config files (``trainer.max_epochs=abc`` where the config has 300), naming the
    key, the type it takes and its config value. Composes the config once more (without those
    overrides) only when some override gives a scalar."""
    missing = object()
    given = {}
    for key, item in _override_keys(argv):
        if item.startswith(("+", "~")) or key.startswith("hydra."):
            continue
        value = OmegaConf.select(cfg, key, default=missing, throw_on_resolution_failure=False)
        if value is not missing and value is not None and isinstance(value, (bool, int, float, str)):
            given[key] = (item, value)
    if not given:
        return
    defaults = _compose(argv, config_name, given)
    if defaults is None:
        return
    for key, (item, value) in given.items():
        default = OmegaConf.select(defaults, key, default=None, throw_on_resolution_failure=False)
        takes = _wrong_type(default, value)
        if takes:
            raise ConfigError(f"{item}: {key} takes {takes} (its config value: {default}), not {value!r}")


def check_keys(given: Iterable[str], known: Iterable[str], what: str) -> None:
    """Raise :class:`ConfigError` for the first of ``given`` that is not in ``known``, naming the nearest
    known key (``data.augment.hu is not a key of data.augment: did you mean data.augment.hue?``)."""
    known = [str(k) for k in known]
    for key in given:
        if key not in known:
            near = _nearest(str(key), known)
            hint = f"did you mean {what}.{near}?" if near else f"its keys: {', '.join(known)}"
            raise ConfigError(f"{what}.{key} is not a key of {what}: {hint}")


class InputError(ValueError):
    """A command-line input that cannot be used (a path that does not exist, a folder without images,
    a camera file that does not parse): reported as one line, without a traceback."""


def input_error_message(error: BaseException) -> str | None:
    """The message of the first of ``error``'s chain that is the user's input or config error
    (:class:`InputError`, :class:`ConfigError`, :class:`MissingExtraError`, one marked by
    :func:`as_input_error`, a file that is missing or already there), or None."""
    errors = list(_chain(error))
    return _ours(errors) or next((str(e) for e in errors if isinstance(e, (FileNotFoundError, FileExistsError))),
                                 None)


def _ours(errors: list[BaseException]) -> str | None:
    return next((str(e) for e in errors if isinstance(e, (InputError, ConfigError, MissingExtraError))
                 or getattr(e, "singleshot6d_input_error", False)), None)


def run_tool(main: Callable[[], Any]) -> Any:
    """``main()`` of a ``python -m singleshot6d.…`` tool; an input or config error
    (:func:`input_error_message`) becomes one line ``error: …`` on stderr and exit status 1
    (``HYDRA_FULL_ERROR=1``: the traceback)."""
    import os
    import sys

    try:
        return main()
    except Exception as error:  # noqa: BLE001 - only the user's errors are reported, the rest re-raised
        message = None if os.environ.get("HYDRA_FULL_ERROR") == "1" else input_error_message(error)
        if message is None:
            raise
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(1) from None


def as_input_error(error: Exception) -> Exception:
    """``error``, marked as the user's input error (reported like :class:`InputError`, type kept)."""
    error.singleshot6d_input_error = True
    return error


def check_input_paths(cfg: DictConfig, keys: tuple[str, ...]) -> None:
    """Raise :class:`InputError` for each of ``cfg[key]`` that names no existing file or folder (before
    anything heavy is imported or loaded). ``best``/``last`` and ``webcam:N`` are names, not paths."""
    for key in keys:
        value = cfg.get(key)
        if value is None or isinstance(value, (dict, DictConfig)) or str(value) in ("best", "last"):
            continue
        if key == "input" and str(value).startswith("webcam:"):
            continue
        if not Path(str(value)).expanduser().exists():
            raise InputError(f"{key}={value}: no such file or folder")


class MissingExtraError(ImportError):
    """An optional part whose packages are not installed; the message names the pip extra."""


def import_extra(module: str, extra: str):
    """``import module`` or :class:`MissingExtraError` naming ``pip install 'singleshot6d[extra]'``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise MissingExtraError(f"{module} is not installed: pip install 'singleshot6d[{extra}]' "
                                f"(or pip install -e '.[{extra}]' in a clone)") from error


def has_module(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


_UNKNOWN_KEY = re.compile(r"Could not override '([^']+)'|Could not delete from config\. '([^']+)' does not exist")
_MISSING_OPTION = re.compile(r"Could not find '([^']+)'")
_MISSING_LISTED = re.compile(r"Could not load '([^']+)/([^'/]+)'")  # an option of a `group=[a,b]` list
_OPTIONS = re.compile(r"Available options in '([^']+)':\s*\n((?:\s+\S.*\n?)+)")
_UNEXPECTED_KWARG = re.compile(r"unexpected keyword argument '([^']+)'")
_MISSING_VALUE = re.compile(r"Missing mandatory value: ([\w.]+)")
_GROUP_NONE = "Config group override must be a string or a list. Got NoneType"


def _chain(error: BaseException) -> Iterator[BaseException]:
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        yield error
        error = error.__cause__ or error.__context__


def _one_line(text: str) -> str:
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def _override_keys(argv: list[str]) -> list[tuple[str, str]]:
    """(key without +/~ prefixes, the override as typed) of the command-line overrides."""
    out = []
    for item in argv:
        if item.startswith("-") or "=" not in item and not item.startswith("~"):
            continue
        out.append((item.partition("=")[0].lstrip("+~"), item))
    return out


def _parse_args(argv: list[str]):
    from hydra._internal.utils import get_args_parser
    try:
        return get_args_parser().parse_known_args(argv)[0]
    except SystemExit:
        return None


def _compose(argv: list[str], config_name: str, leave_out: Collection[str]) -> DictConfig | None:
    """The config without the overrides of the keys ``leave_out`` (and without sweep lists), or None if
    that fails too."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    args = _parse_args(argv)
    if args is None:
        return None
    overrides = [o for o in args.overrides if o.partition("=")[0].lstrip("+~") not in leave_out
                 and "," not in o.partition("=")[2] and "(" not in o.partition("=")[2]]
    config_dir = Path(args.config_dir).resolve() if args.config_dir else CONF
    if args.config_dir:
        overrides.append(f"hydra.searchpath=[file://{CONF}]")
    running = GlobalHydra.instance().hydra  # the Hydra of a running job: restored afterwards
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
            return compose(args.config_name or config_name, overrides=overrides)
    except Exception:  # noqa: BLE001 - only for a hint
        return None
    finally:
        GlobalHydra.instance().clear()
        if running is not None:
            GlobalHydra.instance().initialize(running)


def _nearest(word: str, choices) -> str | None:
    found = difflib.get_close_matches(word, [str(c) for c in choices], n=1, cutoff=0.6)
    return found[0] if found else None


def suggest_key(cfg: DictConfig | None, key: str) -> str | None:
    """The existing dotted key nearest to ``key`` (same parent, else the nearest parent), or None."""
    if cfg is None:
        return None
    parent, _, last = key.rpartition(".")
    node = OmegaConf.select(cfg, parent, default=None) if parent else cfg
    if isinstance(node, DictConfig):
        near = _nearest(last, node.keys())
        return f"{parent}.{near}" if near and parent else near
    if parent:
        near_parent = suggest_key(cfg, parent)
        if near_parent:
            node = OmegaConf.select(cfg, near_parent, default=None)
            near = _nearest(last, node.keys()) if isinstance(node, DictConfig) else None
            return f"{near_parent}.{near or last}"
    return None


def _unknown_key_message(key: str, argv: list[str], config_name: str) -> str:
    new = renamed_key(key)
    if new:
        return renamed_message(key, new, next((item for k, item in _override_keys(argv) if k == key), None))
    near = suggest_key(_compose(argv, config_name, (key,)), key)
    hint = f"did you mean {near}?" if near else "`--cfg job` lists the keys"
    return f"{key} is not a config key: {hint}"


def _missing_option_message(text: str, argv: list[str]) -> str:
    group, _, option = _MISSING_OPTION.search(text).group(1).rpartition("/")
    listed = _OPTIONS.search(text)
    options = listed.group(2).split() if listed else []
    typed = next((item for key, item in _override_keys(argv) if key == group), None)
    near = _nearest(option, options)
    what = typed or f"{group}={option}"
    hint = f"did you mean {group}={near}? " if near else ""
    return f"{what}: config group {group} has no option {option!r}; {hint}options: {', '.join(options) or 'none'}"


def _listed_option_message(text: str, argv: list[str]) -> str | None:
    """For ``group=[a,b]`` naming an option the group does not have: its options, and for ``objects``
    where a list of one's own object folders goes (``custom_objects``)."""
    group, option = _MISSING_LISTED.search(text).groups()
    typed = next((item for key, item in _override_keys(argv) if key == group and "[" in item), None)
    if typed is None:
        return None
    options = sorted(f.stem for f in (CONF / group).glob("*.yaml"))
    hint = (f"; the folders of your own objects under data.root are a list of custom_objects: "
            f"experiment=custom_multi_cpu 'custom_{typed}'" if group == "objects" else "")
    return f"{typed}: config group {group} has no option {option!r} (options: {', '.join(options)}){hint}"


def _group_value_message(argv: list[str]) -> str | None:
    """For ``group=[{…}]`` (values given to a config group, which takes option names): what to write."""
    for key, item in _override_keys(argv):
        if (CONF / key).is_dir() and "{" in item.partition("=")[2]:
            options = sorted(f.stem for f in (CONF / key).glob("*.yaml"))
            return (f"{item}: {key} is a config group, so it takes an option name ({', '.join(options)}), "
                    f"not values; write the values into a config file of {key}/ (--config-dir adds a folder)")
    return None


def config_error_message(error: BaseException, argv: list[str], config_name: str = "train") -> str | None:
    """One line for a config error (or a missing input file), or None for anything else (a bug: the
    caller re-raises it with its traceback)."""
    errors = list(_chain(error))
    ours = _ours(errors)
    if ours is not None:  # ours first: Hydra wraps an error of a config's target in its own
        return ours
    text = "\n".join(str(e) for e in errors)
    match = _UNKNOWN_KEY.search(text)
    if match:
        return _unknown_key_message(match.group(1) or match.group(2), argv, config_name)
    if _MISSING_OPTION.search(text):
        return _missing_option_message(text, argv)
    if _MISSING_LISTED.search(text):
        message = _listed_option_message(text, argv)
        if message:
            return message
    match = _UNEXPECTED_KWARG.search(text)
    if match:
        given = [key for key, _ in _override_keys(argv) if key.rpartition(".")[2] == match.group(1)]
        if given:
            return _unknown_key_message(given[0], argv, config_name)
    match = _MISSING_VALUE.search(text)
    if match:
        key = match.group(1)
        return f"{key} is not set (the config marks it ???): add {key}=<value> to the command"
    if _GROUP_NONE in text:
        typed = [item for key, item in _override_keys(argv) if item.endswith("=null")]
        group = typed[0].partition("=")[0] if typed else "GROUP"
        return (f"{typed[0] if typed else 'GROUP=null'}: a config group takes an option name; "
                f"to leave the group out write ~{group}")
    if any(isinstance(e, TypeError) for e in errors):
        message = _group_value_message(argv)
        if message:
            return message
    missing = next((e for e in errors if isinstance(e, FileNotFoundError)), None)
    if missing is not None:  # a data folder, checkpoint or input the command names
        return str(missing)
    for e in errors:
        if type(e).__name__ in ("ConfigCompositionException", "OverrideParseException", "MissingConfigException",
                                "InstantiationException") or isinstance(e, OmegaConfBaseException):
            return _one_line(e)
    return None
