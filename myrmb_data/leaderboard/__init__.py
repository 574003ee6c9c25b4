"""The MyRMB leaderboard: validate, score and store submissions; render and check the board.

``records`` (what a submission and the board hold), ``pages`` (its README, HTML and JSON) and
``board`` (submit, check, rebase, render), each using only those before it.

A submission is a predictions CSV (``sample_id,score``, one row per test sample of one task) and a
metadata JSON (``SubmissionMeta``). ``submit`` refuses anything malformed with one ``MyRMBError`` line and
writes nothing; a valid one is scored by ``iqa.evaluate`` exactly as ``myrmb eval-iqa --predictions``, and
stored as ``<board>/submissions/<slug>.json`` (metadata + result) beside ``<slug>.csv`` (the predictions,
so that ``check`` can rescore it). The board is rendered from the stored files only:
``<board>/README.md`` and a static, sortable ``<board>/index.html``.

Nothing from a submission is executed or unpickled: the CSV is parsed by pandas as text, the metadata by
``json`` and pydantic, and every string is HTML-escaped when rendered.
"""

from myrmb_data.leaderboard.board import (  # noqa: F401
    board_lock,
    check,
    check_ids_belong,
    load_submissions,
    metadata_template,
    rebase,
    render,
    require_board,
    score,
    submit,
)
from myrmb_data.leaderboard.pages import (  # noqa: F401
    board_json,
    read_board_json,
    render_html,
    render_markdown,
)
from myrmb_data.leaderboard.records import (  # noqa: F401
    BOARD_FORMAT,
    BOARD_SPLIT,
    COLUMNS,
    MAX_META_BYTES,
    N_BOOT,
    SUBMISSION_FORMAT,
    TRAINING_LABEL,
    URL,
    Board,
    BoardEntry,
    Finite,
    Interval,
    StoredResult,
    StoredSubmission,
    SubmissionMeta,
    board_build,
    hidden_characters,
    parse_meta,
    parse_meta_text,
    slugify,
)
