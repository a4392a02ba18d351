"""Reading a teacher answer set: as a bounded stream (a gzip bomb is refused within a few MB),
once per run, with the same checks on every path (import and --llm answers:), and a
progress bar for a large import. Small generated sets; no model is loaded."""

import tracemalloc
import zlib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ihac_cli.cli import app
from ihac_cli.errors import UserError
from ihac_cli.llm import answers as answers_mod
from ihac_cli.llm.answers import AnswersBackend, import_answers, read_answers
from ihac_cli.llm.cache import PromptCache

from .answer_sets import MODEL, TINY, dumps, sdk_entries, shipped_entries, write_set

runner = CliRunner()


def _bomb(path, inflated):
    """A valid header, then ``inflated`` bytes of one endless line: a few hundred KB on disk."""
    header = {"format": "ihac-answers", "version": 1, "backend": MODEL[0], "model": MODEL[1], "tasks": [],
              "entries": 1, "sha256": "0" * 64, "ihac": "test"}
    z = zlib.compressobj(9, zlib.DEFLATED, 31)
    with path.open("wb") as fh:
        fh.write(z.compress((dumps(header) + "\n").encode()))
        block = b"0" * (1 << 20)
        for _ in range(inflated >> 20):
            fh.write(z.compress(block))
        fh.write(z.flush())


def test_a_gzip_bomb_is_refused_with_one_line_in_bounded_memory(tmp_path):
    bomb = tmp_path / "bomb.jsonl.gz"
    _bomb(bomb, 96 << 20)
    assert bomb.stat().st_size < 200_000
    tracemalloc.start()
    try:
        with pytest.raises(UserError, match="longer than 1 MiB") as err:
            read_answers(bomb)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20, f"peak {peak / 2**20:.0f} MiB"
    assert "\n" not in str(err.value)
    result = runner.invoke(app, ["llm", "import", str(bomb), "--llm-cache", str(tmp_path / "c")])
    assert result.exit_code == 2 and len(result.output.strip().splitlines()) == 1, result.output


def test_a_set_larger_than_the_cap_is_refused_while_read(tmp_path, monkeypatch):
    entries = sdk_entries()[:1] * 4000  # identical duplicates: tolerated, but they count
    path = tmp_path / "big.jsonl.gz"
    write_set(path, entries)
    monkeypatch.setattr(answers_mod, "MAX_SET_BYTES", 1 << 20)
    with pytest.raises(UserError, match="holds more than 1 MiB once decompressed"):
        read_answers(path)


def test_more_entries_than_the_header_says_stop_the_read_at_once(tmp_path):
    entries = sdk_entries()[:2]
    path = tmp_path / "s.jsonl"
    write_set(path, entries, entries=1)
    with pytest.raises(UserError, match=r"more entries than the 1 its header says \(line 3\)"):
        read_answers(path)


def test_a_header_naming_another_model_is_refused_by_import_and_by_answers_alike(tmp_path):
    path = tmp_path / "mislabelled.jsonl"
    write_set(path, sdk_entries()[:2], model="Vicuna-7B")
    needle = "not of local:Vicuna-7B as its header says"
    imported = runner.invoke(app, ["llm", "import", str(path), "--llm-cache", str(tmp_path / "c")])
    trained = runner.invoke(app, ["train", *TINY, "--runs-dir", str(tmp_path / "runs"), "--llm", f"answers:{path}",
                                  "--no-llm-cache"])
    for result in (imported, trained):
        assert result.exit_code == 2 and needle in result.output, result.output
        assert "holds no answer" not in result.output
    assert imported.output.strip() == trained.output.strip()
    with pytest.raises(UserError, match=needle):
        AnswersBackend(str(path))
    # --as-model loads them under one model's name, as the error says
    header = import_answers(path, PromptCache(tmp_path / "c2"), as_model="local:mine")
    assert header["imported_as"] == "local:mine"


def test_duplicate_keys_with_different_answers_are_refused_naming_the_line(tmp_path):
    entries = sdk_entries()[:3]
    changed = {**entries[1], "value": [[-0.5]] * len(entries[1]["value"])}
    path = tmp_path / "dup.jsonl"
    write_set(path, [*entries, changed])
    with pytest.raises(UserError, match=r"line 5 repeats the key of line 3 .* with a different answer"):
        read_answers(path)
    same = tmp_path / "same.jsonl"
    write_set(same, [*entries, entries[1]])  # the same answer twice: harmless
    assert len({e['key'] for e in read_answers(same)[1]}) == 3


def test_train_reads_the_set_once(tmp_path, monkeypatch):
    path = tmp_path / "sdk.jsonl"
    write_set(path, [e for e in shipped_entries()[1] if e["task"] == "SimpleDoorKey"])
    opened = []
    real_open = Path.open

    def counting(self, *args, **kwargs):
        if Path(self).name == path.name:
            opened.append(args)
        return real_open(self, *args, **kwargs)

    monkeypatch.setattr(Path, "open", counting)
    done = runner.invoke(app, ["train", *TINY, "--runs-dir", str(tmp_path / "runs"), "--llm", f"answers:{path}",
                               "--no-llm-cache"])
    assert done.exit_code == 0, done.output
    assert len(opened) == 1


def test_importing_a_large_set_shows_a_progress_bar_and_a_small_one_none(tmp_path, monkeypatch):
    shown = []

    class Recording(answers_mod._Progress):
        def __init__(self, path, total, what="reading"):
            super().__init__(path, total, what)
            shown.append(what)

    monkeypatch.setattr(answers_mod, "_Progress", Recording)
    path = tmp_path / "s.jsonl.gz"
    write_set(path, sdk_entries())
    import_answers(path, PromptCache(tmp_path / "c"))
    assert shown == []
    monkeypatch.setattr(answers_mod, "PROGRESS_BYTES", 1)
    monkeypatch.setattr(answers_mod, "_LOADED", {})
    import_answers(path, PromptCache(tmp_path / "c"))
    assert shown == ["reading", "importing"]
