"""Opening the LCM connection a scenario names."""

from __future__ import annotations

from pydrake.lcm import DrakeLcm, DrakeLcmParams

from drake_shapeservo.scenario.hardware import LcmConfig


def MakeDrakeLcm(config: LcmConfig, *, lcm_url: str | None = None) -> DrakeLcm:
    """Opens a DrakeLcm from the scenario's ``hardware.lcm`` section.

    Args:
        config: URL, channel suffix and deferral of the connection.
        lcm_url: if given, replaces ``config.lcm_url`` (the command line's
            ``--lcm-url``).

    Returns:
        A DrakeLcm; udpm URLs open their socket here unless deferred.
    """
    return DrakeLcm(
        DrakeLcmParams(
            lcm_url=config.lcm_url if lcm_url is None else lcm_url,
            channel_suffix=config.channel_suffix,
            defer_initialization=config.defer_initialization,
        )
    )
