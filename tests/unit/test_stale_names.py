"""No message, help text, docstring, comment or doc names a DVC stage that dvc.yaml lacks.

A mention is `dvc repro [-f ...] <stage> ...`, `<stage>@<item>` (a foreach stage's item), "stage `<stage>`",
"the `<stage>` stage", "(DVC stage <stage>)" and "stage <name_with_underscores>". `<stage>@<item>` needs a
foreach/matrix stage: one `train` stage trains every pattern, so `train@<pattern>` is stale.
"""

from __future__ import annotations

import re
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]
# what a user reads: package and stage code, the docs, the benchmarks' messages (reports/ is history: it
# may name the stages of its time)
GLOBS = (
    "src/**/*.py",
    "pipelines/*.py",
    "README.md",
    "CONTRIBUTING.md",
    "docs/**/*.md",
    "docs/**/*.py",
    "bench/**/*.py",
    "bench/README.md",
    "Makefile",
)
NAME = r"[a-z][\w-]*(?:@(?:<[^>\s]*>|\{[^}\s]*\}|[\w-]+))?"
MENTIONS = (
    # train@<pattern>, evaluate@{name}, train@missing-2-4 (not user@host, x-ekf@<alias>, git@github.com)
    re.compile(r"(?<![\w\-:/.>])([a-z][a-z_]*@(?:<[^>\s]*>|\{[^}\s]*\}|[\w-]+(?![\w-]*\.\w)))"),
    re.compile(rf"\b[Ss]tage [`\"']+({NAME})[`\"']"),  # stage `train`, Stage ``window``
    re.compile(rf"\bthe [`\"']+({NAME})[`\"']+ stage\b"),  # the `evaluate` stage
    re.compile(rf"\bDVC stage ({NAME})\)"),  # a help text's "(DVC stage train)" (not a heading's "DVC stage deps")
    re.compile(r"\b[Ss]tage ([a-z]+(?:_[a-z]+)+)\b"),  # stage train_history
    re.compile(r"\bthe ([a-z]+(?:_[a-z]+)+) stage\b"),  # the train_history stage
)
REPRO = re.compile(r"\bdvc repro(?=[\s`'\")]|$)")
ARGS = re.compile(r"(?:[ \t]+[^\s`'\"]+)*")  # up to a closing quote or backtick
# words of a sentence that can follow `dvc repro` written without quotes ("or dvc repro with those values")
PROSE = {"with", "in", "on", "and", "or", "then", "first", "again", "to", "for", "the", "from", "after", "is"}


def dvc_stages(dvc_yaml: Path = REPO / "dvc.yaml") -> tuple[set[str], set[str]]:
    """(every stage name, the foreach/matrix ones)."""
    stages = yaml.safe_load(dvc_yaml.read_text())["stages"]
    return set(stages), {n for n, s in stages.items() if isinstance(s, dict) and ({"foreach", "matrix"} & set(s))}


def repro_targets(args: str) -> list[str]:
    """The stage names of one `dvc repro ...` (flags skipped, placeholders like <stage> skipped)."""
    out = []
    for token in args.split():
        if token.startswith("-"):
            continue  # -f, --single-item, --downstream: flags
        word = token.rstrip(",;:.)")
        if word in PROSE or not re.fullmatch(NAME, word):
            break  # key=value, a path, a sentence going on
        out.append(word)
        if word != token:  # punctuation ends the command
            break
    return [w for w in out if not w.startswith("<")]


def mentions(text: str) -> list[tuple[int, str]]:
    """(line number, stage name as written) of every stage a text names."""
    out: dict[tuple[int, str], None] = {}  # a name two patterns find is one mention
    for i, line in enumerate(text.splitlines(), 1):
        for rx in MENTIONS:
            out.update(((i, m.group(1)), None) for m in rx.finditer(line))
        for rest in REPRO.split(line)[1:]:  # each command up to the next one
            out.update(((i, name), None) for name in repro_targets(ARGS.match(rest).group(0)))
    return list(out)


def stale(name: str, stages: set[str], foreach: set[str]) -> bool:
    if name.startswith("<"):
        return False  # a placeholder such as `<stage>`
    base, at, _item = name.partition("@")
    return base not in (foreach if at else stages)


def scanned_files(root: Path = REPO) -> list[Path]:
    return sorted({p for g in GLOBS for p in root.glob(g) if p.is_file() and "__pycache__" not in p.parts})


def test_the_scanner_finds_stale_and_current_names():
    text = (
        'raise DataError(p, "file", "rerun it: dvc repro -f train@{record.pattern}")\n'
        '"""DVC stage `evaluate@<pattern>`: score one pattern."""\n'
        "run `dvc repro --single-item train_history outage, with tracking on`; the `promote` stage\n"
        "or dvc repro with those values; dvc repro -f window; stage `fit`; (DVC stage summarize)\n"
        "## DVC stage dependencies\n"
        "models:/libeamsnet-<pattern>@champion libeamsnet-ekf@<alias> http://user:pw@host git@github.com:x\n"
    )
    found = mentions(text)
    assert found == [
        (1, "train@{record.pattern}"),
        (2, "evaluate@<pattern>"),
        (3, "promote"),
        (3, "train_history"),
        (3, "outage"),
        (4, "fit"),
        (4, "summarize"),
        (4, "window"),
    ]
    stages, foreach = {"train", "evaluate", "train_history", "outage", "promote", "summarize", "window"}, set()
    assert sorted({n for _, n in found if stale(n, stages, foreach)}) == [
        "evaluate@<pattern>",
        "fit",
        "train@{record.pattern}",
    ]
    assert not stale("train@<pattern>", stages, {"train"})  # a foreach stage's item is fine


def test_no_file_names_a_stage_dvc_yaml_lacks():
    stages, foreach = dvc_stages()
    assert {"download", "window", "train", "evaluate"} <= stages
    files = scanned_files()
    assert len(files) > 50 and REPO / "pipelines" / "train.py" in files
    seen, problems = 0, []
    for path in files:
        for line, name in mentions(path.read_text(errors="replace")):
            seen += 1
            if stale(name, stages, foreach):
                problems.append(
                    f"{path.relative_to(REPO)}:{line}: names DVC stage {name!r}; dvc.yaml has {sorted(stages)}"
                )
    assert seen >= 20  # the patterns still find the current mentions (a broken regex would pass silently)
    assert not problems, "\n".join(problems)
