"""Summary of a mutmut 2 run: the score per module and every mutant not killed, with its diff.

Run in the directory of the run's `.mutmut-cache` (`make mutation` does):
`python mutation_report.py [CACHE [MUTMUT]]`. Suspicious mutants (killed, but slowly) count
as killed; survivors, timeouts and untested mutants do not. The reasons why the survivors
are equivalent are in MUTATION.md next to this file.
"""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from collections import Counter, defaultdict

KILLED = frozenset({"ok_killed", "ok_suspicious"})


def _diff(mutmut: str, mutant_id: int) -> list[str]:
    out = subprocess.run([mutmut, "show", str(mutant_id)], capture_output=True, text=True,
                         check=False).stdout
    return [ln for ln in out.splitlines()
            if ln[:1] in ("+", "-") and ln[1:].strip() and not ln.startswith(("+++", "---"))]


def main(argv: list[str]) -> int:
    """Print the report; return 0 (the make target decides what fails)."""
    cache = argv[1] if len(argv) > 1 else ".mutmut-cache"
    mutmut = argv[2] if len(argv) > 2 else "mutmut"
    con = sqlite3.connect(cache)
    rows = con.execute(
        "select m.id, m.status, f.filename, l.line_number from Mutant m "
        "join Line l on m.line = l.id join SourceFile f on l.sourcefile = f.id "
        "order by f.filename, m.id").fetchall()
    per_file: dict[str, Counter[str]] = defaultdict(Counter)
    for _, status, filename, _ in rows:
        per_file[filename][status] += 1
    print(f"{'module':<24}{'mutants':>8}{'killed':>8}{'left':>6}{'score':>9}")
    for filename, counts in sorted(per_file.items()):
        total, killed = sum(counts.values()), sum(counts[s] for s in KILLED)
        print(f"{filename:<24}{total:>8}{killed:>8}{total - killed:>6}"
              f"{100 * killed / total:>8.1f}%")
    total = len(rows)
    killed = sum(1 for _, status, _, _ in rows if status in KILLED)
    score = 100 * killed / total if total else 0.0
    print(f"{'total':<24}{total:>8}{killed:>8}{total - killed:>6}{score:>8.1f}%")
    for mutant_id, status, filename, line in rows:
        if status not in KILLED:
            print(f"\n#{mutant_id} {status} {filename}:{line + 1}")
            for ln in _diff(mutmut, mutant_id):
                print(f"    {ln[0]} {ln[1:].strip()}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
