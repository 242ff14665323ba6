"""League self-play: :func:`league` trains learners against a pool of their own past policies, rated by Elo and
sampled by prioritised fictitious self-play.

- :mod:`.league_play` — :func:`league`, matches and outcomes.
- :mod:`.ratings` — Elo ratings and PFSP weights.
- :mod:`.payoff` — the payoff matrix, forgetting checks and the league report.
"""

from .league_play import LeagueResult, league

__all__ = ["LeagueResult", "league"]
