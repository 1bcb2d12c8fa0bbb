"""vhr.io.results: results.json and the generated sections of docs/results.md."""

from __future__ import annotations

import json

import pytest

from vhr.io import results as R


def test_sections_are_replaced_and_kept_sorted(tmp_path, monkeypatch):
    page = tmp_path / "results.md"
    monkeypatch.setenv("VHR_RESULTS_MD", str(page))
    R.write_results("b-fast", tmp_path / "b", command="vhr b evaluate --fast", split="train 0-3, val 4, test 5",
                    table=[{"method": "ours", "L1 mm": 0.5}, {"method": "zero", "L1 mm": 1.0}],
                    summary={"l1": 0.5, "n": 3})
    R.write_results("a", tmp_path / "a", command="vhr a evaluate", split="s", table=[{"x": 1}], summary={"k": 1.5})
    R.write_results("b-fast", tmp_path / "b", command="vhr b evaluate --fast", split="s2",
                    table=[{"method": "ours", "L1 mm": 0.25}], summary={"l1": 0.25}, seconds=12.0)
    text = page.read_text()
    assert text.startswith("# Results")
    assert text.count("## b-fast") == 1 and text.count("## a") == 1
    assert text.index("## a") < text.index("## b-fast")
    assert "0.25" in text and "| ours | 0.5 |" not in text  # the old table is gone
    assert "`l1=0.25`" in text and "- took 12 s" in text and "split: s2" in text
    rec = json.loads((tmp_path / "b" / "results.json").read_text())
    assert rec["summary"] == {"l1": 0.25} and rec["key_line"] == "l1=0.25" and rec["name"] == "b-fast"
    assert rec["commit"] and rec["date"] and rec["machine"]


def test_an_empty_setting_writes_no_page(tmp_path, monkeypatch):
    monkeypatch.setenv("VHR_RESULTS_MD", "")
    assert R.results_md_path() is None
    R.write_results("x", tmp_path, command="c", split="s", table=[], summary={"a": 1})
    assert (tmp_path / "results.json").is_file() and not list(tmp_path.glob("*.md"))


def test_key_line_and_bad_names(tmp_path):
    assert R.key_line({"psnr": 27.84651, "n": 6, "tag": "fast"}) == "psnr=27.85 n=6 tag=fast"
    with pytest.raises(ValueError, match="'name'"):
        R.write_results("two words", tmp_path, command="c", split="s", table=[], summary={})


def test_the_repository_page_is_found_from_a_checkout(monkeypatch):
    monkeypatch.delenv("VHR_RESULTS_MD", raising=False)
    p = R.results_md_path()
    assert p is not None and p.name == "results.md" and p.parent.name == "docs"
