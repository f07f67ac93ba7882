"""What ``promote`` reports per pattern (``PromotionRow``) and its console table (``format_table``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


# ------------------------------------------------------------------------------------ promotion
@dataclass
class PromotionRow:
    pattern: str
    registered_model: str
    data_source: str
    champion_version: str | None
    champion_vaf: float | None
    candidate_version: str | None
    candidate_vaf: float | None
    previous_champion: str | None
    action: str  # first champion | promoted | kept | kept, newest blocked | unchanged | blocked | no versions
    blocked: dict[str, str] = field(default_factory=dict)  # version -> why it may not be champion
    note: str = ""  # an alias removed from a rejected version, or `champion` left on another source's

    def as_dict(self) -> dict:
        return asdict(self)


def format_table(rows: list[PromotionRow]) -> str:
    """pattern | champion | its test VAF | candidate (newest) | its VAF | action."""
    f = lambda x: "-" if x is None else f"{x:.3f}"
    head = ("pattern", "champion", "champion VAF %", "candidate", "candidate VAF %", "action")
    body = [
        (
            r.pattern,
            f"v{r.champion_version}" if r.champion_version else "-",
            f(r.champion_vaf),
            f"v{r.candidate_version}" if r.candidate_version else "-",
            f(r.candidate_vaf),
            r.action,
        )
        for r in rows
    ]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()
    return "\n".join([line(head), line(["-" * w for w in widths]), *map(line, body)])
