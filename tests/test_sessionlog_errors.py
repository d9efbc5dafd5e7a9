"""Bad log files: one line naming the file and the problem, exit status 2, never a traceback."""

from __future__ import annotations

import io
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader
from mcap_checks import damaged

from hil.cli import main
from hil.sessionlog import SessionLog, load


def hil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, timeout=120)


def hil_here(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """The command in this process (faster than a subprocess; a traceback would fail the
    test as an exception)."""
    capsys.readouterr()
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("good") / "good.mcap"
    # Small chunks: a cut at any point falls after some of them.
    with SessionLog(path, {"config": {"a": 1}}, threaded=False, chunk_size=16 * 1024) as log:
        for k in range(2000):
            log.log_frame(can.Message(timestamp=1.7e9 + k * 0.005, arbitration_id=0x21,
                                      data=bytes(8)), "rx")
            log.log_state(k * 0.005, 0.0, 0.0, 0.0, 0.0, 0.0)
    return path.read_bytes()


def _flip(data: bytes) -> bytes:
    """Damage the middle of the first chunk: its CRC no longer matches."""
    return damaged(data, data.index(b"zstd") + 200)


CASES: dict[str, tuple[Callable[[bytes], bytes] | None, str]] = {
    "missing": (None, "no such file"),
    "text": (lambda d: b"this is not an mcap file\n", "not an MCAP file"),
    "empty": (lambda d: b"", "empty file"),
    "magic only": (lambda d: d[:5], "truncated"),
    "header only": (lambda d: d[:120], "truncated"),
    "inside first chunk": (lambda d: d[: d.index(b"zstd") + 100], "truncated"),
    "damaged chunk": (_flip, "damaged"),
    "png": (lambda d: b"\x89PNG\r\n\x1a\n" + bytes(100), "not an MCAP file"),
}


@pytest.mark.parametrize("command", ["report", "export", "repair"])
@pytest.mark.parametrize("case", list(CASES))
def test_bad_file_is_one_line_and_exit_2(good: bytes, tmp_path: Path, command: str,
                                         case: str, capsys: pytest.CaptureFixture[str]) -> None:
    make, problem = CASES[case]
    path = tmp_path / "bad.mcap"
    if make is not None:
        path.write_bytes(make(good))
    before = path.read_bytes() if path.exists() else None
    extra = [str(tmp_path / "out.blf")] if command == "export" else []
    code, out, err = hil_here(capsys, command, str(path), *extra)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"hil {command}: error: {path}: ")
    assert problem in lines[0]
    assert out == ""
    if before is not None:
        assert path.read_bytes() == before  # repair refused: the original is untouched
    assert not (tmp_path / "out.blf").exists()


def test_a_real_process_says_it_in_one_line(tmp_path: Path) -> None:
    proc = hil("report", str(tmp_path / "missing.mcap"))
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == f"hil report: error: {tmp_path / 'missing.mcap'}: no such file\n"


def test_truncated_after_complete_chunks_is_read_and_said(good: bytes, tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    path.write_bytes(good[: len(good) // 2])
    proc = hil("report", str(path))
    assert proc.returncode == 0, proc.stderr
    assert f"{path}: truncated" in proc.stderr and "read up to byte" in proc.stderr
    out = tmp_path / "cut.log"
    proc = hil("export", str(path), str(out))
    assert proc.returncode == 0 and "truncated" in proc.stderr
    assert 0 < len(list(can.LogReader(out))) < 2000


def test_damaged_file_salvaged_on_request(good: bytes, tmp_path: Path) -> None:
    path = tmp_path / "damaged.mcap"
    # Damage the last chunk only: everything before it survives a salvage.
    summary = make_reader(io.BytesIO(good)).get_summary()
    assert summary is not None
    last = summary.chunk_indexes[-1]
    path.write_bytes(damaged(good, last.chunk_start_offset + last.chunk_length // 2, 20))
    assert hil("repair", str(path)).returncode == 2
    proc = hil("repair", "--salvage", str(path), str(tmp_path / "saved.mcap"))
    assert proc.returncode == 0, proc.stderr
    assert "damaged" in proc.stderr
    saved = load(tmp_path / "saved.mcap")
    assert saved.status.complete and 0 < len(saved.frames) < 2000


@pytest.mark.parametrize(("args", "problem"), [
    (("export", "{good}", "{tmp}/out.xyz"), "unknown log format"),
    (("import", "{tmp}/none.blf", "{tmp}/o.mcap"), "no such file"),
    (("import", "{tmp}/junk.blf", "{tmp}/o.mcap"), "cannot parse"),
    (("import", "{tmp}/junk.xyz", "{tmp}/o.mcap"), "unknown log format"),
    (("sim", "--log", "{tmp}/no/dir/x.mcap"), "cannot write"),
])
def test_bad_arguments(good: bytes, tmp_path: Path, args: tuple[str, ...], problem: str,
                       capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "good.mcap").write_bytes(good)
    (tmp_path / "junk.blf").write_bytes(b"junk")
    (tmp_path / "junk.xyz").write_bytes(b"junk")
    code, _, err = hil_here(capsys, *(a.format(good=tmp_path / "good.mcap", tmp=tmp_path)
                                      for a in args))
    assert code == 2, err
    assert problem in err.strip().splitlines()[-1]
    assert not (tmp_path / "o.mcap").exists()


@pytest.mark.parametrize("out", ["trace.blf", "trace.asc", "trace"])
def test_import_writes_only_to_a_name_that_says_mcap(good: bytes, tmp_path: Path, out: str,
                                                     capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    # OUT.mcap, as its usage says: MCAP written under a CAN log's name would pass for one.
    (tmp_path / "good.mcap").write_bytes(good)
    trace = tmp_path / "trace.log"
    assert hil_here(capsys, "export", str(tmp_path / "good.mcap"), str(trace))[0] == 0
    code, _, err = hil_here(capsys, "import", str(trace), str(tmp_path / out))
    assert code == 2, err
    assert f"{out}: hil import writes a session log (MCAP)" in err.strip().splitlines()[-1]
    assert not (tmp_path / out).exists()
    assert hil_here(capsys, "import", str(trace), str(tmp_path / "trace.MCAP"))[0] == 0
    assert len(load(tmp_path / "trace.MCAP").frames) == 2000
