"""
Model files under faults: atomic saves (a save killed at any moment leaves the previous file whole) and one clear
error, naming the file and the problem, for every kind of bad file (empty, truncated, not a zip, a damaged member,
missing, another class's, another version's).
"""

import base64
import io
import json
import os
import random
import signal
import time
import zipfile

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3 import PPO

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.common import atomic
from sb3_vbppe.common.model_file import ModelFileError
from tests._helpers import ITER, SMALL, make, search_state


@pytest.fixture(scope="module")
def trained():
    """A VBPPE model after one iteration (read it; do not train it on)."""
    return make(VBPPE).learn(ITER, log_interval=None)


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(atomic.TEMP_SUFFIX))


def rewrite(source, target, change):
    """Copy the zip ``source`` to ``target`` with ``change(members)`` applied to its ``{name: bytes}`` (valid CRCs)."""
    with zipfile.ZipFile(source) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    change(members)
    with zipfile.ZipFile(target, "w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)


def edit_data(**entries):
    def change(members):
        data = json.loads(members["data"])
        data.update(entries)
        members["data"] = json.dumps(data).encode()

    return change


# --- atomic saves ---------------------------------------------------------------------------------------------------


def test_save_names_the_file_as_sb3_and_leaves_no_temporary_file(tmp_path, trained):
    trained.save(tmp_path / "model")  # SB3 appends .zip to a name without a suffix
    trained.save(str(tmp_path / "sub" / "m.zip"))  # creates the folder, as SB3 does
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip", "sub"]  # nothing else
    assert VBPPE.load(tmp_path / "model").n_iterations == 1  # found as model.zip
    assert VBPPE.load(tmp_path / "sub" / "m.zip").n_iterations == 1
    assert leftovers(tmp_path) == [] and leftovers(tmp_path / "sub") == []
    (tmp_path / "folder.zip").mkdir()
    with pytest.raises(IsADirectoryError, match="is a folder"):
        trained.save(tmp_path / "folder.zip")


def test_a_failed_save_leaves_the_previous_file(tmp_path, trained, monkeypatch):
    path = tmp_path / "model.zip"
    make(VBPPE).save(path)  # the previous file: before any iteration
    before = path.read_bytes()

    def full_disk(obj, file, *args, **kwargs):
        file.write(b"half a tensor")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("stable_baselines3.common.save_util.th.save", full_disk)
    with pytest.raises(OSError, match="No space left"):
        trained.save(path)
    assert path.read_bytes() == before and leftovers(tmp_path) == []
    assert VBPPE.load(path).n_iterations == 0


def test_a_save_killed_at_any_moment_leaves_a_loadable_file(tmp_path, trained):
    """
    A forked child saves two models in turn to one path, without end; it is SIGKILLed at random moments. After each
    kill the file loads and is one of the two models, whole, and at most one temporary file is left beside it, however
    many kills came before (the next save takes it over). A temporary file left behind shows that a kill landed in the
    middle of a save (the case atomic saves are for); the test goes on until five did.
    """
    path = tmp_path / "model.zip"
    models = [make(VBPPE), trained]
    states = [search_state(m) for m in models]
    models[0].save(path)
    rng = random.Random(0)
    torn = 0
    for _round in range(60):
        pid = os.fork()
        if pid == 0:  # the child: save, save, save, ... until killed
            try:
                i = 0
                while True:
                    models[i % 2].save(path)
                    i += 1
            finally:
                os._exit(1)
        time.sleep(rng.uniform(0.0, 0.05))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        loaded = VBPPE.load(path)
        state = search_state(loaded)
        assert any(all(th.equal(state[k], s[k]) for k in s) for s in states)
        left = leftovers(tmp_path)
        assert left in ([], [".model.zip.tmp"]), left
        torn += len(left)
        if torn >= 5:
            break
    assert torn >= 5, "too few kills landed inside a save: the test did not test atomicity"
    models[0].save(path)  # the next save takes the temporary file over and leaves none
    assert leftovers(tmp_path) == []


def test_concurrent_saves_to_one_path_each_replace_it_whole(tmp_path, trained):
    """Two processes saving different models to one path at once: the file is always one of them, whole."""
    path = tmp_path / "model.zip"
    models = [make(VBPPE), trained]
    states = [search_state(m) for m in models]
    children = []
    for i in range(2):
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                for _ in range(15):
                    models[i].save(path)
                code = 0
            finally:
                os._exit(code)
        children.append(pid)
    for pid in children:
        _, status = os.waitpid(pid, 0)
        assert status == 0
    state = search_state(VBPPE.load(path))
    assert any(all(th.equal(state[k], s[k]) for k in s) for s in states)
    assert leftovers(tmp_path) == []


# --- bad files: one ModelFileError (a ValueError) naming the file and the problem ----------------------------------


def _bad_file(kind, folder, good):
    path = folder / f"{kind}.zip"
    raw = good.read_bytes()
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    elif kind == "not_a_zip":
        path.write_bytes(b"not a zip file")
    elif kind == "flipped_bytes_in_policy":  # the stored bytes of policy.pth damaged: its CRC fails
        with zipfile.ZipFile(good) as archive:
            info = archive.getinfo("policy.pth")
        start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 64
        damaged = bytearray(raw)
        damaged[start : start + 16] = bytes(16)
        path.write_bytes(bytes(damaged))
    elif kind == "garbage_policy":  # policy.pth replaced by garbage with a valid CRC: torch cannot unpickle it
        rewrite(good, path, lambda m: m.update({"policy.pth": b"\x80\x02garbage"}))
    elif kind == "missing_member":
        rewrite(good, path, lambda m: m.pop("rng.pth"))
    elif kind == "unknown_class_in_data":  # as a file whose pickled space came from a library version not installed
        pickled = base64.b64encode(b"cno_such_module\nSpace\n.").decode()
        rewrite(good, path, edit_data(observation_space={":type:": "<class 'x'>", ":serialized:": pickled}))
    elif kind == "newer_version":
        rewrite(good, path, edit_data(_sb3_vbppe_version="99.0.0"))
    elif kind == "ppo":
        PPO("MlpPolicy", "Pendulum-v1", n_steps=64).save(path)
    elif kind == "ephe_rw":
        EPHERW("MlpPolicy", "Pendulum-v1", **SMALL).save(path)
    return path


BAD_FILES = {
    "empty": "is empty",
    "truncated": r"is truncated \(\d+ bytes\).*load an earlier checkpoint",
    "not_a_zip": "is not a zip archive",
    "flipped_bytes_in_policy": "is damaged: its member 'policy.pth' fails its checksum",
    "garbage_policy": "has a damaged member 'policy.pth'",
    "missing_member": r"lacks the members \['rng.pth'\]",
    "unknown_class_in_data": "'data' entry that cannot be unpickled",
    "newer_version": r"saved by sb3-vbppe 99.0.0, newer than this .*upgrade",
    "ppo": "is not a model saved by sb3-vbppe, so not of VBPPE",
    "ephe_rw": r"holds a model of EPHERW, not of VBPPE; load it with EPHERW\.load",
}


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_a_bad_file_gets_one_clear_error(kind, tmp_path, trained):
    good = tmp_path / "good.zip"
    trained.save(good)
    path = _bad_file(kind, tmp_path, good)
    with pytest.raises(ModelFileError, match=BAD_FILES[kind]) as caught:
        VBPPE.load(path)
    assert str(caught.value).startswith(repr(str(path)))  # names the file
    assert isinstance(caught.value, ValueError) and caught.value.path == repr(str(path))
    with open(path, "rb") as file, pytest.raises(ModelFileError, match=BAD_FILES[kind]):  # a file object too
        VBPPE.load(file)


def test_a_missing_file_is_named_as_given_never_zip_zip(tmp_path):
    with pytest.raises(FileNotFoundError) as caught:
        VBPPE.load(tmp_path / "x.zip")
    assert str(tmp_path / "x.zip") in str(caught.value) and ".zip.zip" not in str(caught.value)
    with pytest.raises(FileNotFoundError) as caught:
        VBPPE.load(str(tmp_path / "x"))
    message = str(caught.value)
    assert repr(str(tmp_path / "x")) in message and repr(str(tmp_path / "x.zip")) in message
    assert ".zip.zip" not in message
    (tmp_path / "folder").mkdir()
    with pytest.raises(ModelFileError, match="is a folder"):
        VBPPE.load(tmp_path / "folder")


def test_version_is_saved_and_an_older_file_without_it_loads(tmp_path, trained):
    import sb3_vbppe

    trained.save(tmp_path / "m.zip")
    with zipfile.ZipFile(tmp_path / "m.zip") as archive:
        assert json.loads(archive.read("data"))["_sb3_vbppe_version"] == sb3_vbppe.__version__

    def drop(members):
        data = json.loads(members["data"])
        del data["_sb3_vbppe_version"]
        members["data"] = json.dumps(data).encode()

    rewrite(tmp_path / "m.zip", tmp_path / "old.zip", drop)
    assert VBPPE.load(tmp_path / "old.zip").n_iterations == 1
    buffer = io.BytesIO(b"")
    with pytest.raises(ModelFileError, match="the BytesIO file object is empty"):
        VBPPE.load(buffer)


def test_other_spaces_are_refused_as_before(tmp_path):
    EPHERW("MlpPolicy", "Pendulum-v1", **SMALL).save(tmp_path / "ephe.zip")
    with pytest.raises(ValueError, match=r"[Oo]bservation spaces do not match"):
        EPHERW.load(tmp_path / "ephe.zip", env=gym.make("CartPole-v1"))
