"""Mutation testing of the modules that compute the reported figures (docs/testing.md).

    python -m bench.mutation [MODULE ...] [--out DIR] [--again] [--sample N [--seed S]]
                             [--source-from DIR] [--tests-from DIR]

For each module (default: all of MODULES) a copy of the working tree is made under DIR
(default bench/results/mutation), mutmut 2 (the `mutation` extra: `pip install -e '.[mutation]'`)
plants its mutants one at a time in the copy, and the module's own test files run against each,
stopping at the first failure. The score is killed / (mutants - equivalent), where timeouts
count as killed and the equivalent mutants are those listed in EQUIVALENT (each with why, in
docs/testing.md). Writes DIR/MODULE.json (every mutant: id, line, status, diff) and prints a
Markdown table. Not part of CI: it runs the test files once per mutant, about a thousand times.

`--again` keeps the last run's mutants and results and tests the others again against the
current test files (after adding tests). `--tests-from DIR` takes the test files from another
tree (e.g. a checkout of an older commit; its missing test files are skipped) and
`--source-from DIR` the module. `--sample N [--seed S]` tests a seeded random sample of N
mutants per module, applied with mutmut's operators (DIR/MODULE-sample.json): for runs of slow
test files.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shlex
import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: Module -> (the path mutmut mutates, the test files run against each mutant, in order).
MODULES: dict[str, tuple[str, tuple[str, ...]]] = {
    "metrics": ("skyseg_edge/metrics.py", ("tests/test_figures_metrics.py", "tests/test_figures_metrics_reference.py",
                                           "tests/test_evaluation_tables.py")),
    "records": ("skyseg_edge/nodes/records.py", ("tests/test_figures_records.py",)),
    "link": ("skyseg_edge/emulation/link.py", ("tests/test_emulation_link.py", "tests/test_figures_link.py")),
    "fusion": ("skyseg_edge/fusion.py", ("tests/test_fusion.py", "tests/test_figures_fusion.py")),
    "protocol": ("skyseg_edge/protocol", ("tests/test_figures_protocol_messages.py", "tests/test_figures_protocol.py",
                                          "tests/test_protocol.py", "tests/test_protocol_fuzz.py")),
}

#: Mutants shown to be equivalent (same behaviour for every input), by module: the source line
#: as mutmut shows it before and after, for matching across runs (mutant ids are not stable).
EQUIVALENT: dict[str, list[tuple[str, str]]] = {
    "metrics": [
        # numpy (2.x) takes any negative size in reshape as the one inferred dimension.
        ("truth = ground_truth.reshape(-1).astype(np.int64)", "truth = ground_truth.reshape(-2).astype(np.int64)"),
        ("pred = prediction.reshape(-1).astype(np.int64)", "pred = prediction.reshape(-2).astype(np.int64)"),
        # Where the union is 0 the true positives are 0 too, and 0 / 0 is already NaN.
        ("return np.where(union > 0, true_positive / union, np.nan)",
         "return np.where(union >= 0, true_positive / union, np.nan)"),
    ],
    "link": [
        # The annotation of a local variable is never evaluated (PEP 526).
        ("base: LinkProfile | None = None", "base: LinkProfile & None = None"),
        # Without a match the next line raises whatever the unit is.
        ('unit = match.group(2).lower() if match else ""', 'unit = match.group(2).lower() if match else "XXXX"'),
        # The tag only names a transmitter in the model's busy-until map; one model uses one
        # sharing mode, so every key it makes has the same tag, whatever its text.
        ('return (("link", src, dst),)', 'return (("XXlinkXX", src, dst),)'),
        ('return (("swarm",),)', 'return (("XXswarmXX",),)'),
    ],
    "protocol": [
        # A message has at most two arrays: the second starts at the first's size either way, and
        # the running offset is not used after the last one.
        ("offset += array.nbytes", "offset = array.nbytes"),
        # msgpack writes every float as 9 bytes: the stamp used for the size does not change it.
        ("header = _packed_header(message, arrays, swarm=swarm, sender=sender, sent_device_ms=0.0)",
         "header = _packed_header(message, arrays, swarm=swarm, sender=sender, sent_device_ms=1.0)"),
        # This line runs only when the sizes differ, so < and <= agree.
        ('problem = "truncated" if data_bytes < end else "followed by trailing bytes"',
         'problem = "truncated" if data_bytes <= end else "followed by trailing bytes"'),
        # numpy's min and max both propagate NaN: one NaN anywhere makes both NaN.
        ("if np.isnan(p_low) or np.isnan(p_high):", "if np.isnan(p_low) and np.isnan(p_high):"),
    ],
}

_KILLED = {"ok_killed", "bad_timeout", "ok_suspicious"}

#: pytest's plugin autoload costs three times the CPU of these test files; none needs a plugin.
_ENV = {**os.environ, "PYTEST_DISABLE_PLUGIN_AUTOLOAD": "1", "PYTHONDONTWRITEBYTECODE": "1"}


def _copy_tree(source: Path, tests: Path, target: Path) -> None:
    if target.exists():
        shutil.rmtree(target)
    ignore = shutil.ignore_patterns(".venv", ".git", "__pycache__", "*.egg-info", ".pytest_cache", ".hypothesis",
                                    "results", "runs", ".mutmut-cache", "mutants")
    shutil.copytree(source, target, ignore=ignore)
    if tests != source:
        shutil.rmtree(target / "tests")
        shutil.copytree(tests / "tests", target / "tests", ignore=ignore)


def _mutants(cache: Path) -> list[dict]:
    with sqlite3.connect(cache) as db:
        rows = db.execute(
            "select Mutant.id, Mutant.status, Line.line_number, Line.line, SourceFile.filename from Mutant"
            " join Line on Mutant.line = Line.id join SourceFile on Line.sourcefile = SourceFile.id"
            " order by Mutant.id").fetchall()
    return [{"id": i, "status": status, "line_number": number + 1, "line": line, "file": file}
            for i, status, number, line, file in rows]


def _show(work: Path, mutant_id: int) -> str:
    shown = subprocess.run([sys.executable, "-m", "mutmut", "show", str(mutant_id)], cwd=work,
                           capture_output=True, text=True)
    return shown.stdout.strip()


def _is_equivalent(module: str, diff: str) -> bool:
    removed = [line[1:].strip() for line in diff.splitlines() if line.startswith("-") and not line.startswith("---")]
    added = [line[1:].strip() for line in diff.splitlines() if line.startswith("+") and not line.startswith("+++")]
    return any(before in removed and after in added for before, after in EQUIVALENT.get(module, []))


#: Runs the test files one after another in one process and stops at the first that fails, so a
#: mutant the first file kills never pays for collecting the others (torch, hypothesis); any
#: failure exits 1, the only status mutmut 2 counts as killed (pytest exits 2 when a mutant
#: breaks the collection, e.g. of a test module that encodes at import).
_STAGES = ("import sys, pytest; sys.exit(next((1 for f in sys.argv[1:] "
           "if pytest.main(['-x', '-q', '-p', 'no:cacheprovider', f])), 0))")


def _runner(test_files: tuple[str, ...]) -> list[str]:
    return [sys.executable, "-c", _STAGES, *test_files]


def sample_module(module: str, out: Path, source: Path, tests: Path, size: int, seed: int) -> dict:
    """The score on a seeded random sample of `size` of the module's mutants (mutmut's mutation
    operators, applied and tested one at a time here): for runs too long to test every mutant."""
    from mutmut import ALL, Context, list_mutations, mutate

    path, test_files = MODULES[module]
    work = out / f"sample-{module}"
    _copy_tree(source, tests, work)
    test_files = tuple(name for name in test_files if (work / name).exists())  # an older tree has fewer
    files = [path] if path.endswith(".py") else sorted(str(f.relative_to(work)) for f in (work / path).rglob("*.py"))
    everything = []
    for name in files:
        text = (work / name).read_text()
        everything += [(name, mutation_id) for mutation_id in list_mutations(Context(source=text, filename=name,
                                                                                      mutation_id=ALL))]
    chosen = sorted(random.Random(seed).sample(range(len(everything)), min(size, len(everything))))
    started = time.monotonic()
    mutants = []
    for number in chosen:
        name, mutation_id = everything[number]
        original = (work / name).read_text()
        mutated, _ = mutate(Context(source=original, filename=name, mutation_id=mutation_id))
        (work / name).write_text(mutated)
        try:
            code = subprocess.run(_runner(test_files), cwd=work, env=_ENV, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, timeout=600).returncode
            status = "ok_killed" if code else "bad_survived"
        except subprocess.TimeoutExpired:
            status = "bad_timeout"
        finally:
            (work / name).write_text(original)
        diff = [f"-{a}" for a in original.splitlines()[mutation_id.line_number:mutation_id.line_number + 1]]
        diff += [f"+{b}" for b in mutated.splitlines()[mutation_id.line_number:mutation_id.line_number + 1]]
        mutants.append({"number": number, "file": name, "line_number": mutation_id.line_number + 1,
                        "status": status, "diff": "\n".join(diff)})
    killed = sum(1 for m in mutants if m["status"] in _KILLED)
    report = {"module": module, "path": path, "tests": list(test_files), "population": len(everything),
              "sample": len(mutants), "seed": seed, "killed": killed,
              "score_pct": round(100 * killed / len(mutants), 1) if mutants else None,
              "duration_s": round(time.monotonic() - started, 1), "all": mutants}
    (out / f"{module}-sample.json").write_text(json.dumps(report, indent=1))
    return report


def run_module(module: str, out: Path, source: Path, tests: Path, again: bool = False) -> dict:
    path, test_files = MODULES[module]
    work = out / f"work-{module}"
    if again and (work / ".mutmut-cache").exists():
        # mutmut keeps killed mutants killed and tests the others again against the new tests.
        shutil.rmtree(work / "tests")
        shutil.copytree(tests / "tests", work / "tests", ignore=shutil.ignore_patterns("__pycache__"))
    else:
        _copy_tree(source, tests, work)
    test_files = tuple(name for name in test_files if (work / name).exists())  # an older tree has fewer
    runner = " ".join(shlex.quote(part) for part in _runner(test_files))
    started = time.monotonic()
    subprocess.run([sys.executable, "-m", "mutmut", "run", "--paths-to-mutate", path, "--tests-dir", "tests",
                    "--runner", runner, "--no-progress", "--simple-output"], cwd=work,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_ENV)
    mutants = _mutants(work / ".mutmut-cache")
    for mutant in mutants:
        if mutant["status"] not in _KILLED:
            mutant["diff"] = _show(work, mutant["id"])
            mutant["equivalent"] = _is_equivalent(module, mutant["diff"])
    equivalent = sum(1 for m in mutants if m.get("equivalent"))
    killed = sum(1 for m in mutants if m["status"] in _KILLED)
    counted = len(mutants) - equivalent
    report = {
        "module": module, "path": path, "tests": list(test_files), "mutants": len(mutants), "killed": killed,
        "equivalent": equivalent, "survived": counted - killed,
        "score_pct": round(100 * killed / counted, 1) if counted else None,
        "duration_s": round(time.monotonic() - started, 1), "runner": runner, "all": mutants,
    }
    (out / f"{module}.json").write_text(json.dumps(report, indent=1))
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.mutation", description=__doc__.split("\n\n")[0])
    parser.add_argument("modules", nargs="*", metavar="MODULE", help=f"of {', '.join(MODULES)} (default: all)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "mutation")
    parser.add_argument("--source-from", type=Path, default=ROOT)
    parser.add_argument("--tests-from", type=Path, default=ROOT)
    parser.add_argument("--sample", type=int, metavar="N",
                        help="test a seeded random sample of N mutants per module instead of all")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--again", action="store_true",
                        help="keep the last run's mutants and results; test the survivors against the current tests")
    args = parser.parse_args(argv)
    unknown = [m for m in args.modules if m not in MODULES]
    if unknown:
        parser.error(f"unknown modules {unknown}; known: {', '.join(MODULES)}")
    args.out.mkdir(parents=True, exist_ok=True)
    print("| module | mutants | killed | equivalent | survived | score |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for module in args.modules or MODULES:
        if args.sample:
            r = sample_module(module, args.out, args.source_from.resolve(), args.tests_from.resolve(),
                              args.sample, args.seed)
            print(f"| {module} | {r['sample']} of {r['population']} (sample) | {r['killed']} | - | "
                  f"{r['sample'] - r['killed']} | {r['score_pct']}% |", flush=True)
            continue
        r = run_module(module, args.out, args.source_from.resolve(), args.tests_from.resolve(), args.again)
        print(f"| {module} | {r['mutants']} | {r['killed']} | {r['equivalent']} | {r['survived']} | "
              f"{r['score_pct']}% |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
