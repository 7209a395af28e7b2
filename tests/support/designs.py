"""Controller designs the tests build on a sampled model's element."""

from __future__ import annotations

from collections.abc import Sequence

from controllers import sdtc
from sim_plant import lti


def sdtc_design(
    g: lti.DiscreteTF, poles: Sequence[float], filter_poles: Sequence[float]
) -> sdtc.SdtcDesign:
    """The SDTC of chapter 3 on ``g``: its closed-loop ``poles``, and a robustness filter
    with real ``filter_poles``."""
    return sdtc.design(
        g.num,
        g.den,
        g.delay,
        closed_loop_poles=poles,
        filter_den=sdtc.filter_denominator(filter_poles),
    )
