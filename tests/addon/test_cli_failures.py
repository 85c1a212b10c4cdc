"""A headless command that fails writes nothing: every argument (files, frames, the folders
written into) is checked before any file is opened, the outputs are written under temporary
names and renamed only once everything succeeded, so every input stays byte-identical.  Its
error is one readable line (no raw Python exception text)."""

from __future__ import annotations

import contextlib
import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

from test_bake import baking  # noqa: E402, F401  (baking: a fixture)
from test_cli import _error_lines, _run_module, _save_chain_scene  # noqa: E402

from coupled_spine_addon.headless import cli  # noqa: E402
from coupled_spine_addon.solving import bake as bake_engine  # noqa: E402

pytestmark = pytest.mark.usefixtures("baking")


def _writable(folder: Path) -> bool:
    try:
        fd, name = tempfile.mkstemp(dir=folder)
    except OSError:
        return False
    os.close(fd)
    os.unlink(name)
    return True


@pytest.fixture
def lock():
    """``lock(folder)``: make ``folder`` unwritable (read-only; immutable too when the tests run
    as root, who writes into read-only folders); unlocked again afterwards."""
    locked: list[tuple[Path, bool]] = []

    def make(folder: Path) -> Path:
        folder.chmod(0o555)
        immutable = False
        if _writable(folder):
            immutable = subprocess.run(["chattr", "+i", str(folder)], capture_output=True,
                                       check=False).returncode == 0
        locked.append((folder, immutable))
        if _writable(folder):
            pytest.skip("cannot make a folder unwritable here")
        return folder

    yield make
    for folder, immutable in locked:
        if immutable:
            subprocess.run(["chattr", "-i", str(folder)], check=False)
        folder.chmod(0o755)


def _digests(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (hidden ones too) and its sha256."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def scenes(tmp_path):
    """A bakeable scene, a second one, a file that is no .blend, and folders: ``locked`` (to
    lock) holding a scene of its own, and ``out``."""
    paths = {"scene": _save_chain_scene(tmp_path / "scene.blend"),
             "other": _save_chain_scene(tmp_path / "other.blend")}
    (tmp_path / "locked").mkdir()
    paths["locked_scene"] = _save_chain_scene(tmp_path / "locked" / "inside.blend")
    paths["garbage"] = tmp_path / "garbage.blend"
    paths["garbage"].write_bytes(b"this is no blend file\n" * 50)
    paths["missing"] = tmp_path / "missing.blend"
    paths["locked"] = tmp_path / "locked"
    paths["out"] = tmp_path / "out"
    paths["out"].mkdir()
    paths["tmp"] = tmp_path
    bpy.ops.wm.read_homefile(use_empty=True)
    return paths


FAILURES = {  # name: (arguments, folders to lock, the error's words, fails before opening)
    "unwritable report folder": (["bake", "{scene}", "--report", "{locked}/r.json"],
                                 ["locked"], "cannot write the report in", True),
    "unwritable output folder": (["bake", "{scene}", "--output", "{locked}/o.blend"],
                                 ["locked"], "cannot write the output in", True),
    "unwritable output-dir": (["bake", "{scene}", "--output-dir", "{locked}"],
                              ["locked"], "cannot write the baked files in", True),
    "unwritable folder of a file baked in place": (["bake", "{locked_scene}"], ["locked"],
                                                   "cannot write the baked file in", True),
    "absurd end": (["bake", "{scene}", "--end", "100000000000"], [],
                   "bad --end 100000000000: Blender's frames run from", True),
    "absurd start": (["bake", "{scene}", "--start", "-5000000", "--end", "3"], [],
                     "bad --start -5000000", True),
    "missing file": (["bake", "{scene}", "{missing}", "--output-dir", "{out}"], [],
                     "no such file", True),
    "garbage file": (["bake", "{garbage}"], [], "not a .blend file", True),
    "garbage beside a good file": (["bake", "{scene}", "{garbage}"], [],
                                   "not a .blend file", True),
    "solve into an unwritable folder": (["solve", "{scene}", "--output", "{locked}/s.blend"],
                                        ["locked"], "cannot write the output in", True),
    "solve an absurd frame": (["solve", "{scene}", "--frame", "99999999999"], [],
                              "bad --frame 99999999999", True),
    "solve garbage": (["solve", "{garbage}"], [], "not a .blend file", True),
    "failure inside the bake": (["bake", "{scene}", "--report", "{out}/r.json"], [],
                                "the bake broke here", False),
}


@pytest.mark.parametrize("name", list(FAILURES))
def test_a_failed_command_leaves_every_file_byte_identical(scenes, lock, capsys, monkeypatch,
                                                          name):
    args, locked, reason, before_opening = FAILURES[name]
    if name == "failure inside the bake":
        real = bake_engine.bake

        def breaking(scene, armatures, start, end, **options):
            options["progress"] = None
            real(scene, armatures, start, start + 2, **options)  # keys written, in memory
            raise bake_engine.BakeError("the bake broke here")

        monkeypatch.setattr(bake_engine, "bake", breaking)
    for key in locked:
        lock(scenes[key])
    before = _digests(scenes["tmp"])
    capsys.readouterr()
    code = cli.main([a.format(**scenes) for a in args])
    err = capsys.readouterr().err
    assert code != 0
    lines = _error_lines(err)
    assert len(lines) == 1 and reason in lines[0], err
    assert "Errno" not in lines[0] and "Error:" not in lines[0].removeprefix(
        "coupled_spine: error:")  # no raw Python exception text
    if before_opening:
        assert bpy.data.filepath == ""  # nothing was opened, so nothing baked
    assert _digests(scenes["tmp"]) == before  # nothing written, nothing left behind


def test_the_report_is_written_before_the_blend_is_replaced(scenes, capsys, monkeypatch):
    """A report that cannot be written (here: made to fail after the checks) leaves the .blend
    baked in place untouched, and no .blend1 either."""
    real_text = cli.StagedFiles.text

    def failing(self, target, text, what=""):
        if what == "the report":
            raise cli.CliError(f"cannot write the report {target}: disk full")
        return real_text(self, target, text, what)

    monkeypatch.setattr(cli.StagedFiles, "text", failing)
    before = _digests(scenes["tmp"])
    code = cli.main(["bake", str(scenes["scene"]), "--report", str(scenes["out"] / "r.json")])
    assert code != 0 and "disk full" in capsys.readouterr().err
    assert _digests(scenes["tmp"]) == before


def test_a_good_bake_still_writes_report_blend_and_backup(scenes, capsys):
    code = cli.main(["bake", str(scenes["scene"]), "--report", str(scenes["out"] / "r.json"),
                     "--quiet"])
    assert code == 0, capsys.readouterr().err
    assert (scenes["out"] / "r.json").is_file()
    assert (scenes["tmp"] / "scene.blend1").is_file()
    assert not [p for p in scenes["tmp"].rglob(".*") if "tmp" in p.name or "probe" in p.name]


# -- Messages and folders shared by bake, farm and demo --------------------------------------


def test_bake_and_farm_both_create_a_missing_output_folder(scenes, capsys):
    baked = scenes["tmp"] / "new" / "baked"
    assert cli.main(["bake", str(scenes["scene"]), "--output-dir", str(baked), "--start", "1",
                     "--end", "3", "--quiet"]) == 0, capsys.readouterr().err
    assert (baked / "scene.blend").is_file()
    job = scenes["tmp"] / "new" / "job"
    assert cli.main(["farm", "bake", str(scenes["scene"]), "--output-dir", str(job)]) == 0, \
        capsys.readouterr().err
    assert (job / "job" / "template.json").is_file()


@pytest.mark.parametrize("command", ["farm", "demo"])
def test_an_unwritable_folder_is_named_in_plain_words(scenes, lock, capsys, command):
    lock(scenes["locked"])
    target = scenes["locked"] / "sub"
    args = (["farm", "bake", str(scenes["scene"]), "--output-dir", str(target)]
            if command == "farm" else ["demo", "--out", str(target), "--cycles", "1"])
    capsys.readouterr()
    assert cli.main(args) != 0
    lines = _error_lines(capsys.readouterr().err)
    assert len(lines) == 1, lines
    assert f"in {scenes['locked']}: " in lines[0]
    assert lines[0].endswith(("permission denied", "operation not permitted")), lines[0]
    assert "PermissionError" not in lines[0] and "Errno" not in lines[0]
    assert not target.exists()


def test_farm_refuses_a_file_that_is_no_blend_when_writing_the_job(scenes, capsys):
    job = scenes["tmp"] / "job"
    assert cli.main(["farm", "bake", str(scenes["garbage"]), "--output-dir", str(job)]) != 0
    lines = _error_lines(capsys.readouterr().err)
    assert len(lines) == 1 and "not a .blend file" in lines[0], lines
    assert not job.exists()


def test_solve_help_shows_the_one_file_it_takes():
    proc = _run_module("solve", "--help")
    assert proc.returncode == 0, proc.stderr
    usage = " ".join(proc.stdout.split("options:")[0].split())
    assert "[FILE]" in usage and "FILE ..." not in usage, usage
    with contextlib.suppress(SystemExit):
        assert cli.main(["solve", "a.blend", "b.blend"]) == 2  # one file only


def test_bake_jobs_check_every_file_before_baking_any(scenes, capsys):
    """``bake a.blend b.blend``: b no .blend, so a is not baked either."""
    before = _digests(scenes["tmp"])
    assert cli.main(["bake", str(scenes["scene"]), str(scenes["other"]),
                     str(scenes["garbage"]), "--jobs", "2"]) != 0
    assert "not a .blend file" in capsys.readouterr().err
    assert _digests(scenes["tmp"]) == before

