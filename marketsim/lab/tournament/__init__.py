"""Tournaments: entrants in seats against background populations, over seeds.

A tournament file lists entrants (agent specs, learners with a training budget), the seats the
focal entrant takes, the backgrounds the other platforms play, and the seeds. Each match
(entrant, seat, background, seed) trains the entrant if it learns, then evaluates every
entrant greedily on the same days (common random numbers); matches run in a local process
pool or as Ray tasks, are recorded as they finish (resumable), and end in ``results.csv``
(one row per evaluation day) and a report with the ranking, cross-play, seats, welfare and
learning curves. See ``docs/tournaments.md``.

- ``load_tournament(path)`` / ``Tournament.from_dict``: validation (``config``), the entrant
  spec and a ladder's entrants (``entrants``: ``entrants_from: DIR``, a folder of
  submissions), their folders' hashes and what changed since a folder was played (``ladder``);
- ``play_match(tournament, match)``: one match (``matches``);
- ``run_tournament(tournament, out_dir, backend=..., workers=...)``: all of them (``play``);
- the standings and the report's tables (``standings``), its figures (``figures``) and the
  report itself (``report``);
- the ``marketsim tournament`` verb: ``marketsim.lab.tournament.cli`` (the command line's
  room, so not re-exported here).
"""

from marketsim.lab.tournament.config import (
    Entrant,
    Match,
    Tournament,
    TournamentError,
    load_tournament,
)
from marketsim.lab.tournament.matches import MatchRecord, play_match
from marketsim.lab.tournament.play import TournamentOutcome, run_tournament

__all__ = [
    "Entrant",
    "Match",
    "MatchRecord",
    "Tournament",
    "TournamentError",
    "TournamentOutcome",
    "load_tournament",
    "play_match",
    "run_tournament",
]
