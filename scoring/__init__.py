"""scoring: the STAGE aggressiveness rule, preference pairs and the scorer service.

Standalone by design: imports numpy, pandas, pyarrow and pyyaml only (the
service's FastAPI/uvicorn are imported when it is started), never SUMO or torch,
so labels can be made, checked and served anywhere. See scoring/README.md.

    from scoring import Rules, score_episode, sample_pairs, read_pairs
"""

from scoring.dataset import load_manifest, read_manifest, score_dataset
from scoring.errors import ScoringError
from scoring.io import PAIR_COLUMNS, SCORE_COLUMNS, read_pairs, read_scores, validate_pairs, write_pairs
from scoring.pairs import drop_ties, merge_pairs, sample_pairs
from scoring.rules import Rules, TermWeights, default_rules_path
from scoring.score import (
    LABEL_A,
    LABEL_B,
    LABEL_TIE,
    SIGNAL_COLUMNS,
    TERM_NAMES,
    label_pairs,
    score_episode,
    score_windows,
    validate_signals,
)

__all__ = [
    "LABEL_A",
    "LABEL_B",
    "LABEL_TIE",
    "PAIR_COLUMNS",
    "SCORE_COLUMNS",
    "SIGNAL_COLUMNS",
    "TERM_NAMES",
    "Rules",
    "ScoringError",
    "TermWeights",
    "default_rules_path",
    "drop_ties",
    "label_pairs",
    "load_manifest",
    "merge_pairs",
    "read_manifest",
    "read_pairs",
    "read_scores",
    "sample_pairs",
    "score_dataset",
    "score_episode",
    "score_windows",
    "validate_pairs",
    "validate_signals",
    "write_pairs",
]
