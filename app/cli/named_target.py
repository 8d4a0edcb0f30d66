"""The target options of every command that takes one target (`efield`, `plan`, `simulate
--experiment tms-motor`): an image point (`--target`, where the command has one), a 10-10
position (`--position C3`), an MNI152 point (`--mni=-37,-21,58`) or a preset (`--preset
m1-hand`), each optionally moved `--anterior-cm N` along the scalp. They are turned into a
site by planning.targets.named exactly as `stimnav targets` turns its options (`sites`
below is that command's code too), so a name means the same point in every command."""

from __future__ import annotations

# deferred imports: the subcommand modules import this one to build the parser
# (app.cli.build_parser), so planning loads only when a command runs.

from stimnav.app.cli import CliError
from stimnav.app.cli.arg_types import finite_float
from stimnav.app.cli.landmark_option import add_landmark_convention, apply_landmark_convention

NAMED = ("position", "mni", "preset")


def add_target_options(parser, *, image_help: str | None = None, title: str = "target (one of)") -> None:
    """The options on `parser`; `image_help` adds `--target X,Y,Z` (image mm) with that help."""
    g = parser.add_argument_group(title)
    if image_help is not None:
        g.add_argument("--target", metavar="X,Y,Z", help=image_help)
    g.add_argument("--position", metavar="NAME", help="a 10-10 position on the subject's skin, e.g. C3 (T3/T4/T5/T6 accepted)")
    g.add_argument("--mni", metavar="X,Y,Z", help="an MNI152 point in mm, written --mni=-37,-21,58")
    # not argparse choices: the presets live in planning (imported only when a command runs),
    # and an unknown one is refused there in one line naming the known ones
    g.add_argument("--preset", metavar="NAME", help="beam-f3 (F3 by Beam et al. 2009) or m1-hand (the M1 hand knob)")
    g.add_argument("--anterior-cm", type=finite_float, metavar="N",
                   help="move the named target N cm anterior along the scalp (the 5 cm rule)")
    add_landmark_convention(parser)


def given(args, others: tuple[str, ...] = ()) -> list[str]:
    """The target options given, as typed (`--position`, ...); `others` are the command's own
    alternatives (e.g. plan's `targets`)."""
    return [f"--{n.replace('_', '-')}" for n in ("target", *NAMED, *others) if getattr(args, n, None) is not None]


def check_one(args, *, others: tuple[str, ...] = (), required: bool = True) -> str | None:
    """Which option gives the target ('target', 'position', 'mni', 'preset' or one of `others`),
    before anything is loaded; two at once, none when `required`, or `--anterior-cm` without a
    named target: CliError."""
    chosen = given(args, others)
    names = [n for n in ("target", *NAMED, *others) if hasattr(args, n)]
    choices = ", ".join(f"--{n.replace('_', '-')}" for n in names)
    if len(chosen) > 1:
        raise CliError(f"{' and '.join(chosen)}: give one target, one of {choices}")
    if not chosen:
        if required:
            raise CliError(f"no target: give one of {choices} (e.g. --position C3 or --mni=-37,-21,58)")
        if getattr(args, "anterior_cm", None) is not None:
            raise CliError("--anterior-cm moves a named target: give --position, --mni or --preset as well")
        return None
    which = chosen[0][2:].replace("-", "_")
    if getattr(args, "anterior_cm", None) is not None and which not in NAMED:
        raise CliError(f"--anterior-cm moves a named target, not {chosen[0]}: use --position, --mni or --preset")
    return which


def sites(subject, *, positions=(), mni=(), mni_points=(), preset: str | None = None,
          anterior_cm: float | None = None) -> list:
    """NamedSites for 10-10 names, MNI texts ('X,Y,Z', several separated by ';'), named MNI
    points ((name, xyz), from a CSV) and a preset, each moved `anterior_cm` along the scalp when
    given: `stimnav targets`' options, and through `named_site` every other command's."""
    from stimnav.planning.targets import named as nt

    out = [nt.eeg_target(subject, name) for name in positions]
    points = (nt.parse_mni(list(mni)) if mni else []) + list(mni_points)
    out += [nt.mni_target(subject, xyz, name) for name, xyz in points]
    if preset is not None:
        out.append(nt.preset_target(subject, preset))
    if anterior_cm is not None:
        out = [nt.anterior_of(subject, t, 10.0 * anterior_cm) for t in out]
    return out


def named_site(args, subject):
    """The one site the named options give (`check_one` first), or None when the target is
    not a named one. An MNI text holding several points is refused: these commands take one."""
    if getattr(args, "mni", None) is not None:
        from stimnav.planning.targets.named import parse_mni

        if len(parse_mni(args.mni)) != 1:
            raise CliError(f"--mni={args.mni}: this command takes one MNI point X,Y,Z; `stimnav targets` takes several")
    subject = apply_landmark_convention(subject, args)
    found = sites(subject, positions=[args.position] if getattr(args, "position", None) is not None else [],
                  mni=[args.mni] if getattr(args, "mni", None) is not None else [],
                  preset=getattr(args, "preset", None), anterior_cm=getattr(args, "anterior_cm", None))
    return found[0] if found else None
