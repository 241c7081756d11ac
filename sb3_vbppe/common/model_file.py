"""
The model file: where ``save`` writes it and what ``load`` checks before it believes it.

A model file is SB3's zip archive (:func:`stable_baselines3.common.save_util.save_to_zip_file`): a ``data`` member
(JSON; the objects JSON cannot hold, e.g. the spaces and the policy class, are cloudpickled in it), one ``.pth``
member per torch state dict (``policy``, ``search_distribution``, ``rng``, ...; read with ``weights_only=True``),
``pytorch_variables.pth``, and SB3's version and system information. sb3-vbppe adds two entries to ``data``: the
class that saved it (``_algorithm``) and its own version (``_sb3_vbppe_version``, since 0.2.0).

:func:`resolve_save_path` and :func:`resolve_load_path` name the file as SB3 does (``.zip`` added to a name without a
suffix) but never try ``x.zip.zip``. :func:`check_model_file` reads the whole archive and raises one
:class:`ModelFileError` naming the file and what is wrong with it (empty, truncated, not a zip archive, a damaged
member, a member that cannot be unpickled, another class's model, a newer version's) instead of a raw ``zipfile``,
``json``, ``pickle`` or ``torch`` exception.
"""

from __future__ import annotations

import io
import json
import pathlib
import re
import warnings
import zipfile
import zlib
from typing import Any

import torch as th
from stable_baselines3.common.save_util import json_to_data

#: This sb3-vbppe's version (``sb3_vbppe/version.txt``, the package's single version source), saved in every file.
VERSION = (pathlib.Path(__file__).resolve().parent.parent / "version.txt").read_text().strip()
#: The zip members every model file of sb3-vbppe has (the state dicts ``load`` restores).
REQUIRED_MEMBERS = ("data", "policy.pth", "search_distribution.pth", "rng.pth")
#: The start of every zip archive (a local file header).
ZIP_MAGIC = b"PK\x03\x04"


class ModelFileError(ValueError):
    """
    A file that ``load`` cannot load: the message names the file and what is wrong with it.

    :param path: the file, as the user named it (or a description of a file object)
    :param problem: what is wrong, e.g. ``"is empty (0 bytes)"``
    """

    def __init__(self, path: str, problem: str) -> None:
        super().__init__(f"{path} {problem}")
        self.path = path
        self.problem = problem


def describe(path: str | pathlib.Path | io.BufferedIOBase) -> str:
    """How an error names ``path``: the quoted path, or the kind of file object."""
    if isinstance(path, (str, pathlib.Path)):
        return repr(str(path))
    name = getattr(path, "name", None)
    return f"the file object {name!r}" if isinstance(name, str) else f"the {type(path).__name__} file object"


def resolve_save_path(path: str | pathlib.Path) -> pathlib.Path:
    """Where ``save(path)`` writes, as in SB3: ``path``, with ``.zip`` appended if it has no suffix."""
    target = pathlib.Path(path)
    return target if target.suffix else target.with_name(target.name + ".zip")


def resolve_load_path(path: str | pathlib.Path) -> pathlib.Path:
    """
    The file ``load(path)`` reads: ``path`` if it exists, else ``path + ".zip"`` if ``path`` has no suffix (as
    ``save`` names it).

    :raises FileNotFoundError: naming the path given and the paths tried
    :raises ModelFileError: if the path is a folder
    """
    given = pathlib.Path(path)
    tried = [given]
    if not given.suffix:
        tried.append(given.with_name(given.name + ".zip"))
    for candidate in tried:
        if candidate.is_dir():
            raise ModelFileError(repr(str(candidate)), "is a folder, not a model file")
        if candidate.exists():
            return candidate
    also = f" (nor {str(tried[1])!r})" if len(tried) > 1 else ""
    raise FileNotFoundError(f"no model file {str(given)!r}{also}: check the path")


def _version_tuple(version: str) -> tuple[int, ...]:
    """``"0.2.0a1"`` -> ``(0, 2, 0)``: the leading numbers of a version string."""
    numbers = re.findall(r"\d+", version.split("+")[0])
    return tuple(int(n) for n in numbers[:3])


def _read_data(archive: zipfile.ZipFile, name: str, custom_objects: dict[str, Any] | None) -> dict[str, Any]:
    try:
        text = archive.read("data").decode()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            data = json_to_data(text, custom_objects=custom_objects)
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ModelFileError(name, f"has a damaged 'data' member (not JSON: {error})") from error
    except Exception as error:  # cloudpickle of an unknown class or module, ...
        raise ModelFileError(name, f"has a 'data' entry that cannot be unpickled ({type(error).__name__}: {error})") from error
    if not isinstance(data, dict):
        raise ModelFileError(name, "has a damaged 'data' member (not a JSON object)")
    for warning in caught:
        text = str(warning.message)
        match = re.match(r"Could not deserialize object (\S+)\.", text)
        if match:
            raise ModelFileError(
                name,
                f"has a 'data' entry {match.group(1)!r} that cannot be unpickled here (made by another version of a "
                f"library?); pass custom_objects={{{match.group(1)!r}: ...}} to load to replace it. {text.splitlines()[-1]}",
            )
    return data


def check_model_file(
    raw: bytes,
    name: str,
    class_name: str,
    version: str,
    custom_objects: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """
    Check that ``raw`` (a whole file's bytes) is a model of ``class_name`` that this version can load, reading every
    member as ``load`` will.

    :param raw: the file's bytes
    :param name: how errors name the file (:func:`describe`)
    :param class_name: the class loading it (``VBPPE``, ``EPHERW``)
    :param version: this sb3-vbppe's version
    :param custom_objects: ``load``'s ``custom_objects`` (entries of ``data`` not to unpickle)
    :return: the file's ``data`` (deserialised)
    :raises ModelFileError: naming the file and what is wrong with it
    """
    if not raw:
        raise ModelFileError(name, "is empty (0 bytes): not a saved model (was its save interrupted by an older version?)")
    try:
        archive = zipfile.ZipFile(io.BytesIO(raw))
    except zipfile.BadZipFile as error:
        if raw.startswith(ZIP_MAGIC):
            raise ModelFileError(
                name,
                f"is truncated ({len(raw)} bytes): it starts as a zip archive but its end (the zip index) is missing, "
                "as when a save is cut short; load an earlier checkpoint",
            ) from error
        raise ModelFileError(name, "is not a zip archive, so not a model saved by sb3-vbppe (or SB3)") from error
    with archive:
        try:
            damaged = archive.testzip()
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, NotImplementedError) as error:
            raise ModelFileError(name, f"is damaged: its zip archive cannot be read ({error})") from error
        if damaged is not None:
            raise ModelFileError(name, f"is damaged: its member {damaged!r} fails its checksum (CRC-32)")
        members = archive.namelist()
        if "data" not in members:
            raise ModelFileError(name, "is a zip archive without a 'data' member: not a model saved by sb3-vbppe (or SB3)")
        data = _read_data(archive, name, custom_objects)
        saved_class = data.get("_algorithm")
        if saved_class != class_name:
            if not saved_class:
                raise ModelFileError(name, f"is not a model saved by sb3-vbppe, so not of {class_name}")
            raise ModelFileError(name, f"holds a model of {saved_class}, not of {class_name}; load it with {saved_class}.load")
        saved_version = data.get("_sb3_vbppe_version")
        if isinstance(saved_version, str) and _version_tuple(saved_version)[:2] > _version_tuple(version)[:2]:
            raise ModelFileError(
                name, f"was saved by sb3-vbppe {saved_version}, newer than this {version}: upgrade sb3-vbppe to load it"
            )
        saved_by = f"sb3-vbppe {saved_version}" if isinstance(saved_version, str) else "sb3-vbppe before 0.2.0"
        missing = [member for member in REQUIRED_MEMBERS if member not in members]
        if missing:
            raise ModelFileError(name, f"lacks the members {missing} of a {class_name} model (saved by {saved_by})")
        for member in members:
            if not member.endswith(".pth"):
                continue
            try:
                with archive.open(member) as file:
                    th.load(file, map_location="cpu", weights_only=True)
            except Exception as error:  # UnpicklingError, RuntimeError, EOFError, ...: torch's many ways to fail
                raise ModelFileError(
                    name, f"has a damaged member {member!r} (saved by {saved_by}): {type(error).__name__}: {error}"
                ) from error
    return data
