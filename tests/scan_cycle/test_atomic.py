"""Outputs written whole or not at all, with the mode a plain open gives, and output paths
checked with one-line messages."""

import os
import stat

import pytest

from scan_cycle.atomic import (
    OutputPathError,
    atomic_open,
    atomic_path,
    check_distinct_outputs,
    check_output_path,
)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_a_finished_file_replaces_the_old_one_and_no_temporary_is_left(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")
    with atomic_open(target, "w", encoding="utf-8") as f:
        f.write("new")
        assert target.read_text() == "old"  # not touched while being written
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_an_error_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(target, "w") as f:
        f.write("half")
        raise RuntimeError("disk gone")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_keep_partial_keeps_what_was_written(tmp_path):
    target = tmp_path / "rows.csv"
    with pytest.raises(KeyboardInterrupt), atomic_open(target, "w", keep_partial=True) as f:
        f.write("header\nrow 1\n")
        raise KeyboardInterrupt
    assert target.read_text() == "header\nrow 1\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rows.csv"]


def test_the_temporary_keeps_the_suffix(tmp_path):
    with atomic_path(tmp_path / "trace.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"png")
    assert (tmp_path / "trace.png").read_bytes() == b"png"


def test_a_new_file_gets_the_mode_of_a_plain_open_and_an_old_one_keeps_its_own(tmp_path):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    with atomic_open(tmp_path / "new.txt") as f:
        f.write("x")
    mode = stat.S_IMODE((tmp_path / "new.txt").stat().st_mode)
    assert mode == stat.S_IMODE(plain.stat().st_mode) == 0o666 & ~_umask()
    os.chmod(plain, 0o640)
    with atomic_open(plain) as f:
        f.write("y")
    assert stat.S_IMODE(plain.stat().st_mode) == 0o640


@pytest.mark.parametrize(
    "path, directory, message",
    [
        ("missing/x.json", False, "--json {tmp}/missing/x.json: the folder does not exist"),
        (".", False, "--json {tmp}: is a folder, not a file"),
        ("file", True, "--json {tmp}/file: exists and is not a folder"),
        ("file/sub", True, "--json {tmp}/file/sub: {tmp}/file is not a folder"),
    ],
)
def test_unwritable_paths_are_one_line_errors(tmp_path, path, directory, message):
    (tmp_path / "file").write_text("")
    p = tmp_path / path if path != "." else tmp_path
    with pytest.raises(OutputPathError) as info:
        check_output_path(p, directory=directory, option="--json")
    assert str(info.value) == message.format(tmp=tmp_path)


def test_writable_paths_pass(tmp_path):
    assert check_output_path(tmp_path / "x.json") == tmp_path / "x.json"
    assert check_output_path(tmp_path / "new" / "figs", directory=True)


def test_a_symbolic_link_is_followed_and_kept(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    with atomic_open(link) as f:
        f.write("new")
    assert link.is_symlink() and target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.json", "real.json"]


def test_a_target_that_is_not_a_regular_file_is_written_in_place(tmp_path):
    # /dev/null stands for a pipe or a terminal: there is nothing to rename over
    check_output_path("/dev/null", option="--json")
    with atomic_open("/dev/null") as f:
        f.write("x")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_an_empty_path_a_folder_no_file_can_be_made_in_and_a_path_given_twice(tmp_path):
    with pytest.raises(OutputPathError, match="^--json: the path is empty$"):
        check_output_path("", option="--json")
    with pytest.raises(OutputPathError, match="cannot create a file in /proc"):
        check_output_path("/proc/x.json", option="--json")  # (os.access passes it as root)
    a, b = tmp_path / "x.json", tmp_path / "." / "x.json"
    with pytest.raises(OutputPathError, match="--json and --trace name the same file"):
        check_distinct_outputs({"--json": a, "--report": None, "--trace": b})
    check_distinct_outputs({"--json": a, "--trace": tmp_path / "y.csv"})
