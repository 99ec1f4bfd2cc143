"""Every exception class of fdq derives from FdqError (one `except FdqError` catches all expected
failures) and keeps its standard base (existing `except ValueError` sites keep working)."""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import pkgutil

import pytest

import fdq_core
import fdq_ros
from fdq_core.errors import FdqError

HAVE_RCLPY = importlib.util.find_spec("rclpy") is not None


def _modules() -> list[str]:
    names = []
    for package in (fdq_core, fdq_ros):
        names += [m.name for m in pkgutil.walk_packages(package.__path__, f"{package.__name__}.")]
    return sorted(names)


def _exception_classes() -> dict[str, type[BaseException]]:
    found = {}
    for name in _modules():
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError:
            if HAVE_RCLPY:
                raise
            continue  # a ROS node module on a machine without ROS
        for _attr, cls in inspect.getmembers(module, inspect.isclass):
            if issubclass(cls, BaseException) and cls.__module__ == name:
                found[f"{name}.{cls.__qualname__}"] = cls
    return found


CLASSES = _exception_classes()


def test_the_walk_finds_the_known_classes() -> None:
    names = {qualified.rsplit(".", 1)[1] for qualified in CLASSES}
    expected = {
        "CheckpointError", "DatasetError", "DatasetWriteError", "MessageFieldError", "InvalidCommand",
        "PolicyMismatchError", "TaskSpecError", "BagConversionError", "StrictModeError", "BagInputError",
        "BagReadError", "TruncatedBagError", "CorruptBagError", "ChecksumBagError", "DatasetIntegrityError",
    }
    if HAVE_RCLPY:
        expected |= {"RecorderError", "EvaluationError"}
    assert expected <= names


@pytest.mark.parametrize("qualified", sorted(CLASSES))
def test_every_exception_class_derives_from_fdq_error(qualified: str) -> None:
    assert issubclass(CLASSES[qualified], FdqError), f"{qualified} lacks the FdqError base (fdq_core/errors.py)"


def test_standard_bases_are_kept() -> None:
    from fdq_core.data import DatasetError
    from fdq_core.training import CheckpointError
    from fdq_ros.convert.converter import BagConversionError, StrictModeError
    from fdq_ros.spec.codec import InvalidCommand, MessageFieldError
    from fdq_ros.spec.contract import PolicyMismatchError
    from fdq_ros.spec.task_spec import TaskSpecError

    for cls in (DatasetError, MessageFieldError, InvalidCommand, PolicyMismatchError, TaskSpecError):
        assert issubclass(cls, ValueError), cls
    assert issubclass(CheckpointError, RuntimeError)
    assert issubclass(StrictModeError, BagConversionError)
    with pytest.raises(FdqError, match="one line"):
        raise TaskSpecError("one line")
