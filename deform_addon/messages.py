"""The panel's message line: what a path without an operator report (a handler, a property) has to say."""

import logging

from . import cache

log = logging.getLogger(__name__)


def tell(ob, sentence):
    """Show a sentence in ob's panel; an empty sentence clears the line.

    Logged as a warning too (the console shows it). Written only when it changes, so a handler does
    not trigger itself again.
    """
    settings = ob.detail_deform
    if sentence:
        log.warning("Detail Deform: %s: %s", ob.name, sentence)
    if settings.message != sentence:
        settings.message = sentence


def tell_warnings(ob):
    """Show the warnings of a bind that ran on a path without a report, if any (see ``tell``)."""
    warnings = cache.take_warnings(ob)
    if warnings:
        tell(ob, " ".join(warnings))
