"""`--landmark-convention`: the lab's landmark definitions, for every command that uses a subject's landmarks."""

from __future__ import annotations

# deferred imports: the subcommand modules import this one to build the parser (app.cli.build_parser),
# so planning loads only when a command runs.

from stimnav.app.cli import CliError


def add_landmark_convention(p) -> None:
    p.add_argument("--landmark-convention", default=None, metavar="NAME",
                   help="place the subject's nasion, inion and ear points by this lab convention before use: "
                   "jurcak2007 (10-20/10-10 pre-auricular points, the default of new subjects), spm (SPM12's "
                   "template, lower at the ears), mne (MNE's fsaverage fiducials); default: as the subject records")


def apply_landmark_convention(subject, args):
    """The subject with its landmarks under --landmark-convention (unchanged without the option)."""
    from stimnav.planning.subject.landmark_conventions import ConventionError, with_convention

    name = getattr(args, "landmark_convention", None)
    try:
        return with_convention(subject, name)
    except ConventionError as e:
        raise CliError(f"--landmark-convention: {e}") from None
