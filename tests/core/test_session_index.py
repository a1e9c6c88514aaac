"""The session index behind `pour sessions` / `pour show`, and unreadable trial files (issue 11.4)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from pourcli import sessions
from pourcli.session_index import INDEX_HEADER, INDEX_NAME, trial_summary
from pourcli.session_index import session_listing as listing_of
from pourcli.sessions import TrialSummary, UnreadableTrial, read_trial, read_trial_summary, write_trial
from pourcli.trial_quality import session_summary, trial_flags


def make_trial(poured: float = 151.5, n: int = 12) -> sessions.Trial:
    t = np.arange(n) / 60
    weight = np.linspace(0, poured, n)
    return sessions.Trial(
        kind="eval", rig="sim", container="red-cup", H_mm=120.0, D_mm=90.0, material="water",
        density_g_per_ml=0.997, initial_g=300.0, target_g=150.0, poured_g=poured, policy="switch-slow",
        model="", seed=3, started_at=sessions.now_iso(), duration_s=n / 60, status="ok", status_reason="",
        t_s=t, angle_deg=t * 100, weight_tick_g=weight, weight_g=weight, omega_model_deg_s=np.full(n, np.nan),
        omega_cmd_deg_s=np.ones(n), weight_raw_g=np.linspace(0, 1, 5 * n), weight_raw_t_s=np.linspace(0, 1, 5 * n),
        extra={"pour_ticks": n, "settled": True, "guard_tripped_s": float("nan")},
    )


@pytest.fixture()
def session(tmp_path: Path) -> Path:
    folder = tmp_path / "s"
    for poured in (100.0, 120.0, 140.0):
        write_trial(folder, make_trial(poured))
    return folder


def session_listing(session: Path) -> list:
    return list(listing_of(session))


def read_index(session: Path) -> dict[str, dict]:
    """The index as {file name: {"state": ..., "summary": {field: value}}} (or "unreadable": reason)."""
    lines = (session / INDEX_NAME).read_text().splitlines()
    assert lines[0] == INDEX_HEADER
    fields = INDEX_HEADER.split("\t")[1].split(",")
    out = {}
    for name, text in (line.split("\t", 1) for line in lines[1:]):
        state, entry = json.loads(text)
        out[name] = ({"state": state, "unreadable": entry} if isinstance(entry, str)
                     else {"state": state, "summary": dict(zip(fields, entry, strict=True))})
    return out


def write_index(session: Path, entries: dict[str, dict]) -> None:
    """`read_index`'s form back to lines; a field left out of a summary leaves its list short."""
    fields = INDEX_HEADER.split("\t")[1].split(",")

    def line(entry: dict) -> str:
        if "unreadable" in entry:
            return json.dumps([entry["state"], entry["unreadable"]])
        return json.dumps([entry["state"], [entry["summary"][f] for f in fields if f in entry["summary"]]])

    body = "".join(f"{name}\t{line(entry)}\n" for name, entry in entries.items())
    (session / INDEX_NAME).write_text(INDEX_HEADER + "\n" + body)


def names(listing) -> list[str]:
    return [t.path.name for t in listing]


def test_summary_matches_the_full_trial(session: Path) -> None:
    path = sessions.list_trials(session)[0]
    full, summary = read_trial(path), read_trial_summary(path)
    for name in ("kind", "container", "poured_g", "seed", "status", "n_ticks", "final_weight_g"):
        assert getattr(summary, name) == getattr(full, name)
    assert summary.max_angle_deg == float(full.angle_deg.max())
    assert summary.raw_samples == len(full.weight_raw_g)
    # The summary keeps the loop's attributes (typed on a full trial, but for `settled`) among its extra ones.
    assert summary.settled == full.settled
    assert summary.extra.keys() == full.loop_attributes().keys() - {"settled"}
    assert trial_flags(summary) == trial_flags(full)
    assert session_summary([summary]) == session_summary([full])


def test_listing_writes_an_index_and_serves_from_it(session: Path) -> None:
    first = session_listing(session)
    assert (session / INDEX_NAME).is_file()
    again = session_listing(session)
    assert names(again) == names(first) == ["0001-eval.h5", "0002-eval.h5", "0003-eval.h5"]
    assert [t.poured_g for t in again] == [100.0, 120.0, 140.0]
    assert all(isinstance(t, TrialSummary) for t in again)
    # Served from the index: a summary planted in it is what comes back (the file did not change).
    raw = read_index(session)
    raw["0002-eval.h5"]["summary"]["container"] = "from-the-index"
    write_index(session, raw)
    assert session_listing(session)[1].container == "from-the-index"
    assert trial_summary(session / "0002-eval.h5").container == "from-the-index"


def test_an_index_for_other_fields_is_rebuilt(session: Path) -> None:
    """An index an older pourcli wrote (another header: other fields, or their values by name) is not trusted."""
    session_listing(session)
    raw = read_index(session)
    raw["0002-eval.h5"]["summary"]["container"] = "from-an-old-index"
    write_index(session, raw)
    text = (session / INDEX_NAME).read_text()
    (session / INDEX_NAME).write_text(text.replace(INDEX_HEADER, "pourcli.session-index/1", 1))
    listing = session_listing(session)
    assert [t.container for t in listing] == ["red-cup"] * 3
    assert read_index(session)["0002-eval.h5"]["summary"]["container"] == "red-cup"  # rewritten, current header


def test_a_changed_file_is_read_again(session: Path) -> None:
    session_listing(session)
    raw = read_index(session)
    raw["0002-eval.h5"]["summary"]["container"] = "stale"
    write_index(session, raw)
    path = session / "0002-eval.h5"
    path.unlink()
    shutil.copyfile(session / "0003-eval.h5", path)  # another file under the same name
    listing = session_listing(session)
    assert listing[1].container == "red-cup" and listing[1].poured_g == 140.0
    assert trial_summary(path).poured_g == 140.0


@pytest.mark.parametrize("damage", ["garbage", "truncated", "wrong-header", "missing-entries", "unsorted", "deleted"])
def test_a_damaged_or_missing_index_hides_no_trial(session: Path, damage: str) -> None:
    session_listing(session)
    index = session / INDEX_NAME
    text = index.read_text()
    if damage == "garbage":
        index.write_bytes(b"\x00\xff not json")
    elif damage == "truncated":
        index.write_text(text[: len(text) // 2])
    elif damage == "wrong-header":
        index.write_text("other/1\n" + text.split("\n", 1)[1])
    elif damage == "missing-entries":
        write_index(session, {})
    elif damage == "unsorted":
        write_index(session, dict(reversed(read_index(session).items())))
    else:
        index.unlink()
    write_trial(session, make_trial(160.0))  # and one the index has never seen
    listing = session_listing(session)
    assert names(listing) == ["0001-eval.h5", "0002-eval.h5", "0003-eval.h5", "0004-eval.h5"]
    assert [t.poured_g for t in listing] == [100.0, 120.0, 140.0, 160.0]


def test_an_unreadable_index_entry_is_read_from_the_file(session: Path) -> None:
    session_listing(session)
    raw = read_index(session)
    del raw["0001-eval.h5"]["summary"]["poured_g"]
    write_index(session, raw)
    assert session_listing(session)[0].poured_g == 100.0


@pytest.mark.parametrize(("name", "value"), [("poured_g", None), ("seed", "seven"), ("settled", 1),
                                             ("n_ticks", True)])
def test_an_index_entry_of_the_wrong_type_is_read_from_the_file(session: Path, name: str, value) -> None:
    """A hand-edited null in the index crashed `pour sessions` and `pour show` (a TypeError in the table)."""
    session_listing(session)
    raw = read_index(session)
    raw["0001-eval.h5"]["summary"][name] = value
    write_index(session, raw)
    first = session_listing(session)[0]
    fresh = read_trial_summary(session / "0001-eval.h5")  # the entry is as read from the file
    for field in ("poured_g", "seed", "settled", "n_ticks"):
        assert getattr(first, field) == getattr(fresh, field) and type(getattr(first, field)) is type(
            getattr(fresh, field)), field


def test_the_index_follows_removed_and_added_trials(session: Path) -> None:
    session_listing(session)
    (session / "0002-eval.h5").unlink()
    write_trial(session, make_trial(160.0))
    assert names(session_listing(session)) == ["0001-eval.h5", "0003-eval.h5", "0004-eval.h5"]
    assert list(read_index(session)) == ["0001-eval.h5", "0003-eval.h5", "0004-eval.h5"]
    assert not [p for p in session.iterdir() if ".tmp" in p.name]


def test_trials_past_9999_are_listed_in_number_order(session: Path) -> None:
    shutil.copyfile(session / "0003-eval.h5", session / "10000-eval.h5")
    shutil.copyfile(session / "0003-eval.h5", session / "9999-eval.h5")
    expected = ["0001-eval.h5", "0002-eval.h5", "0003-eval.h5", "9999-eval.h5", "10000-eval.h5"]
    assert [p.name for p in sessions.list_trials(session)] == expected
    assert names(session_listing(session)) == expected


def break_one(session: Path) -> Path:
    bad = session / "0002-eval.h5"
    bad.write_bytes(b"not an hdf5 file")
    return bad


def test_an_unreadable_file_is_listed_with_why_and_the_rest_go_on(session: Path) -> None:
    bad = break_one(session)
    for _ in range(2):  # also when its state is served from the index
        listing = session_listing(session)
        assert names(listing) == ["0001-eval.h5", "0002-eval.h5", "0003-eval.h5"]
        assert isinstance(listing[1], UnreadableTrial) and "unreadable trial" in listing[1].reason
        assert [t.poured_g for t in listing if isinstance(t, TrialSummary)] == [100.0, 140.0]
    with pytest.raises(sessions.TrialError, match="unreadable"):
        trial_summary(bad)
    write_trial(session, make_trial(1.0)).replace(bad)  # repaired: read again
    assert isinstance(session_listing(session)[1], TrialSummary)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_a_file_without_read_permission_is_unreadable_then_readable_after_chmod(session: Path) -> None:
    path = session / "0001-eval.h5"
    path.chmod(0)
    assert isinstance(session_listing(session)[0], UnreadableTrial)
    path.chmod(0o644)  # only the change time moves: the index must notice
    assert isinstance(session_listing(session)[0], TrialSummary)


def test_a_read_only_session_is_listed_without_an_index(session: Path) -> None:
    (session / INDEX_NAME).unlink(missing_ok=True)
    session.chmod(0o555)
    try:
        assert len(session_listing(session)) == 3
    finally:
        session.chmod(0o755)


def test_pour_sessions_and_show_with_an_unreadable_file(workspace: Path, pour_cli) -> None:
    folder = workspace / "sessions" / "mixed"
    for poured in (100.0, 120.0, 140.0):
        write_trial(folder, make_trial(poured))
    bad = break_one(folder)
    code, out, _ = pour_cli("sessions", "--json")
    assert code == 0
    (doc,) = json.loads(out)
    assert doc["n_trials"] == 2 and doc["n_unreadable"] == 1
    assert doc["unreadable"][0]["trial"] == str(bad) and "unreadable trial" in doc["unreadable"][0]["error"]
    code, out, _ = pour_cli("sessions")
    assert code == 0 and "0003-eval.h5" in out and "unreadable: " in out
    code, out, _ = pour_cli("show", str(folder / "0003-eval.h5"), "--json")
    assert code == 0 and json.loads(out)["poured_g"] == 140.0 and json.loads(out)["raw_samples"] == 60
    code, _, err = pour_cli("show", str(bad))
    assert code == 2 and "unreadable trial" in err and len(err.strip().splitlines()) == 1


def test_pour_export_leaves_out_an_unreadable_file(workspace: Path, pour_cli, tmp_path: Path) -> None:
    folder = workspace / "sessions" / "mixed"
    for poured in (100.0, 120.0, 140.0):
        write_trial(folder, make_trial(poured))
    bad = break_one(folder)
    out_file = tmp_path / "out.h5"
    code, out, err = pour_cli("export", "mixed", str(out_file), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["trials"] == 2 and doc["unreadable"][0]["trial"] == str(bad)
    assert bad.name in err


def test_a_session_folder_that_cannot_be_read_is_listed_as_such(workspace: Path, pour_cli, monkeypatch) -> None:
    for name in ("a", "b"):
        write_trial(workspace / "sessions" / name, make_trial())
    real_scandir = os.scandir

    def scandir(path):
        if Path(path).name == "a":
            raise PermissionError(13, "Permission denied")
        return real_scandir(path)

    monkeypatch.setattr(os, "scandir", scandir)
    code, out, _ = pour_cli("sessions", "--json")
    assert code == 0
    a, b = json.loads(out)
    assert a["n_trials"] == 0 and "unreadable session folder (Permission denied)" in a["unreadable"][0]["error"]
    assert b["n_trials"] == 1
    code, out, _ = pour_cli("sessions")
    assert code == 0 and "unreadable session folder" in out and "0001-eval.h5" in out


def test_a_read_only_session_is_listed_in_full_without_an_index(session: Path, monkeypatch) -> None:
    """On a read-only file system every write fails with EROFS, even the unlink of a missing file
    (`missing_ok` does not cover it): the listing raised after its first lines."""
    import builtins

    real_open, real_unlink = builtins.open, Path.unlink

    def read_only_open(file, mode="r", *args, **kwargs):
        if "w" in mode and str(file).startswith(str(session)):
            raise OSError(30, "Read-only file system", str(file))
        return real_open(file, mode, *args, **kwargs)

    def read_only_unlink(self, missing_ok=False):
        if self.is_relative_to(session):
            raise OSError(30, "Read-only file system", str(self))
        return real_unlink(self, missing_ok=missing_ok)

    monkeypatch.setattr(builtins, "open", read_only_open)
    monkeypatch.setattr(Path, "unlink", read_only_unlink)
    listed = session_listing(session)
    assert names(listed) == ["0001-eval.h5", "0002-eval.h5", "0003-eval.h5"]
    assert all(isinstance(t, TrialSummary) for t in listed) and not (session / INDEX_NAME).exists()
