"""The panel's message line: what a path without an operator report (a handler, a property) has to say."""

import logging

from . import cache

log = logging.getLogger(__name__)


def tell(ob, sentence):
    """Show a sentence in ob's panel; an empty sentence clears the line.

    Written, and logged as a warning (the console shows it), only when it changes, so a handler does
    not trigger itself again and a sentence that stands (a target gone) is not logged on every frame.
    """
    settings = ob.detail_deform
    if settings.message != sentence:
        if sentence:
            log.warning("Detail Deform: %s: %s", ob.name, sentence)
        settings.message = sentence


def tell_warnings(ob):
    """Show the warnings of a bind that ran on a path without a report, if any (see ``tell``)."""
    warnings = cache.take_warnings(ob)
    if warnings:
        tell(ob, " ".join(warnings))
