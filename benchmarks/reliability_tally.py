"""What bench_reliability counts per attack, and its table.

Columns (None: the column does not apply to the attack, shown as –):

* tried: inputs sent, kills made or requests of the soak;
* refused: answered with a refusal (or a failure) that names its reason;
* accepted: answered and accepted (a legitimate input served, a restarted node that serves);
* crashed: rig processes that died without being killed by the bench;
* hung: answered only after the timeout, or never while the node answers nothing else;
* lost: never answered while the node answers other requests;
* bogus: measurements counted from a window in which the arm was not driven;
* files lost / overwritten: a policy file gone or unreadable / a file the learner must not touch changed;
* unexplained: a refusal without a reason, or a failure naming the wrong one (a failure of the bench).
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from typing import Any

COLUMNS = (
    "tried",
    "refused",
    "accepted",
    "crashed",
    "hung",
    "lost",
    "bogus",
    "files_lost",
    "files_overwritten",
    "unexplained",
)
# The target: every one of these is 0 (lost too: a request must never vanish).
MUST_BE_ZERO = ("crashed", "hung", "lost", "bogus", "files_lost", "files_overwritten", "unexplained")
MIN_REASON_CHARS = 8  # "refused: " followed by nothing, or a bare code, names no reason


def has_reason(text: str) -> bool:
    """A refusal's reason: some words after any leading "refused:" (not an empty or one-word message)."""
    reason = re.sub(r"^\s*refused:\s*", "", text or "")
    return len(reason.strip()) >= MIN_REASON_CHARS and " " in reason.strip()


@dataclass
class Tally:
    """One attack's counts; ``bogus`` and the file columns stay None where they do not apply."""

    title: str
    tried: int = 0
    refused: int = 0
    accepted: int = 0
    crashed: int = 0
    hung: int = 0
    lost: int = 0
    bogus: int | None = None
    files_lost: int | None = None
    files_overwritten: int | None = None
    unexplained: int = 0
    expect_refusal: bool = False  # every input is bad: an accepted one is shown among the examples
    examples: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    def answer(self, what: str, refused: bool, message: str) -> None:
        """One answered input; a refusal must name its reason."""
        self.tried += 1
        if refused:
            self.refused += 1
            if not has_reason(message):
                self.unexplained += 1
        else:
            self.accepted += 1
        notable = (refused and not has_reason(message)) or (not refused and self.expect_refusal)
        if len(self.examples) < 4 or notable:
            flag = "ACCEPTED " if not refused and self.expect_refusal else ""
            self.examples.append(f"{flag}{what}: {' '.join(str(message).split())[:160]}")

    def unanswered(self, what: str, hung: bool) -> None:
        self.tried += 1
        self.hung += hung
        self.lost += not hung
        self.examples.append(f"{what}: {'hung' if hung else 'lost'}")

    def row(self) -> dict[str, Any]:
        return asdict(self)

    def failures(self) -> list[str]:
        return [f"{self.title}: {c} {getattr(self, c)}" for c in MUST_BE_ZERO if getattr(self, c)]


def table(tallies: list[Tally]) -> str:
    """A markdown table: one row per attack, COLUMNS, and a total row."""
    head = ["attack", *(c.replace("_", " ") for c in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def cell(v: int | None) -> str:
        return "–" if v is None else str(v)

    for t in tallies:
        lines.append("| " + " | ".join([t.title, *(cell(getattr(t, c)) for c in COLUMNS)]) + " |")
    total = [sum(getattr(t, c) or 0 for t in tallies) for c in COLUMNS]
    lines.append("| **total** | " + " | ".join(f"**{v}**" for v in total) + " |")
    return "\n".join(lines)
