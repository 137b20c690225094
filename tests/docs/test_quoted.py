"""Every number the README and the manuals quote from a run matches a fresh run (tests/docs/quoted.py).

Each quote's pattern must be in its file; each distinct scenario of the registry runs once (in
this process, the crank-angle engine unless the quote says otherwise), and each quoted number must
equal the fresh value to its printed precision, each quoted line the printed line verbatim.
"""
from __future__ import annotations

import contextlib
import io
import re
import time

import pytest

from tests.docs.quoted import QUOTES, ROOT, Quote, Value


def _number(text: str) -> tuple[float, float]:
    """A quoted number and half a unit of its last digit."""
    t = text.replace("−", "-").replace(",", "")
    decimals = len(t.partition(".")[2])
    return float(t), 0.5 * 10.0 ** -decimals


def matches(quote: Quote) -> list[re.Match]:
    return list(quote.regex().finditer((ROOT / quote.file).read_text()))


def label(quote: Quote) -> str:
    return f"{quote.file}: {quote.pattern[:70]!r}"


@pytest.mark.parametrize("quote", QUOTES, ids=label)
def test_every_quote_is_in_its_file(quote):
    found = matches(quote)
    assert found, f"not found in {quote.file} (reworded? update tests/docs/quoted.py)"
    assert quote.regex().groups == len(quote.values), "one value per quoted number"


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """{Run: Result} of every distinct run of the registry and {argv: printed text} of its commands,
    each once."""
    from twin import api
    from twin.workflows.cli import main
    runs = list(dict.fromkeys(r for quote in QUOTES for v in quote.values for r in v.runs))
    results, t0 = {}, time.perf_counter()
    for r in runs:
        results[r] = api.run(api.load_scenario(ROOT / r.scenario, r.over))
    printed = {}
    for argv in dict.fromkeys(v.argv for quote in QUOTES for v in quote.values if v.argv):
        out, buf = tmp_path_factory.mktemp("cmd"), io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
            main([*argv, "--out", str(out)])
        printed[argv] = buf.getvalue()
    print(f"\n{len(runs)} runs and {len(printed)} commands for {len(QUOTES)} quotes in "
          f"{time.perf_counter() - t0:.1f} s")
    return results, printed


def fresh_value(v: Value, fresh):
    results, printed = fresh
    if v.argv:
        return v.get(printed[v.argv])
    return v.get([results[r] for r in v.runs])


def test_quoted_numbers_match_a_fresh_run(fresh):
    bad, checked = [], 0
    for quote in QUOTES:
        for match in matches(quote):
            line = (ROOT / quote.file).read_text()[:match.start()].count("\n") + 1
            for text, v in zip(match.groups(), quote.values):
                if v.get is None:
                    continue
                got = fresh_value(v, fresh)
                checked += 1
                where = f"{quote.file}:{line}: {v.what}"
                if isinstance(got, str):
                    if " ".join(text.split()) != " ".join(got.split()):
                        bad.append(f"{where}: the doc has {text!r}, the run prints {got!r}")
                    continue
                value, half = _number(text)
                tol = v.tol if v.tol is not None else half
                if got is None or not abs(got - value) <= tol * (1 + 1e-9):
                    bad.append(f"{where}: the doc has {text}, the fresh value is {got!r}")
    assert bad == [], f"{len(bad)} of {checked} quoted values are stale:\n" + "\n".join(bad)


#: README numbers with a run's unit that are not a run's output (a timing)
NOT_FROM_A_RUN = (r"0\.1–0\.3 s of it the simulation",)
RUN_UNIT = re.compile(r"(?<![\w.])[−+-]?\d[\d,]*(?:\.\d+)?(?=\s?(?:m/s³|m/s²|m/s\^1\.75|°(?!C)|N·m))"
                      r"|(?<![\w.])\d+\.\d{3}(?=\s?s\b)")


def test_every_run_number_in_the_readme_is_registered():
    """The README is the front door: each number it gives in m/s³, m/s², m/s^1.75, °, N·m, or in
    seconds to the millisecond, lies inside a quote of the registry (so a fresh run checks it)."""
    text = (ROOT / "README.md").read_text()
    spans = [(m.start(), m.end()) for quote in QUOTES if quote.file == "README.md" for m in matches(quote)]
    spans += [(m.start(), m.end()) for p in NOT_FROM_A_RUN for m in re.finditer(p, text)]
    loose = [f"README.md:{text[:m.start()].count(chr(10)) + 1}: {text[m.start():m.end() + 8]!r}"
             for m in RUN_UNIT.finditer(text) if not any(a <= m.start() < b for a, b in spans)]
    assert loose == []
