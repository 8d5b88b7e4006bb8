"""The campaign options shared by ``verify``, ``check``, ``report`` and ``sweep``."""

from __future__ import annotations

import argparse

__all__ = ["add_campaign_arguments", "campaign_options"]


def add_campaign_arguments(parser: argparse.ArgumentParser, *, what: str = "Monte Carlo") -> None:
    """Add ``--scheduler``, ``--workers``, ``--store``, ``--fresh`` and ``--chunk`` to a parser.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    what : str
        What the campaign computes, for the help text.
    """
    g = parser.add_argument_group(f"campaign ({what} in chunks, docs/campaigns.md)")
    g.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="Dask scheduler tcp://HOST:PORT of a running cluster, 'local' (a LocalCluster "
                        "on this machine's cores) or 'in-process' (default: $FPCONTROL_SCHEDULER, else "
                        "in-process for small campaigns and a LocalCluster for big ones)")
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="LocalCluster worker processes (default: the usable cores)")
    g.add_argument("--store", metavar="DIR", default=None,
                   help="campaign directory (one Parquet file per chunk and a manifest); re-running "
                        "the same command resumes from it")
    g.add_argument("--fresh", action="store_true",
                   help="discard what --store holds and start again")
    g.add_argument("--chunk", type=int, default=None, metavar="N",
                   help="items per chunk (default: 1000 Monte Carlo runs with LQR, 10 with MPC/NMPC; "
                        "a resumed store keeps its own)")


def campaign_options(args, *, progress: bool | None = None):
    """:class:`~fpcontrol.verify.campaign.CampaignOptions` of parsed arguments.

    Parameters
    ----------
    args : argparse.Namespace
    progress : bool, optional
        Override the progress default (a bar on a terminal, a line per 10 % otherwise).
    """
    from ..errors import CampaignError
    from ..verify.campaign import CampaignOptions, check_scheduler

    for name in ("workers", "chunk"):
        v = getattr(args, name, None)
        if v is not None and v < 1:
            raise CampaignError(f"--{name} = {v} must be >= 1")
    if args.fresh and args.store is None:
        raise CampaignError("--fresh needs --store DIR (it discards that store's results)")
    check_scheduler(args.scheduler)
    return CampaignOptions(scheduler=args.scheduler, workers=args.workers, store=args.store,
                           fresh=bool(args.fresh), chunk_size=args.chunk, progress=progress)
