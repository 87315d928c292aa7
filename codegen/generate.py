"""Render the filter templates for a profile into a folder."""
from __future__ import annotations

from pathlib import Path

import jinja2

from yawkit.host.spec.profile import Profile

from .context import filter_context

TEMPLATES = Path(__file__).parent / "templates"
FIXED_SOURCES = ("yaw_filter.h", "yaw_filter.c")
FLOAT_SOURCES = ("yaw_filter_float.h", "yaw_filter_float.c")


def environment() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES),
                              undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True)


def render(name: str, context: dict) -> str:
    return environment().get_template(name + ".j2").render(**context)


def write_filter_sources(profile: Profile, out_dir: str | Path, method: str | None = None,
                         variant: str = "fixed") -> list[Path]:
    """Write yaw_filter.h/.c (variant "fixed"), yaw_filter_float.h/.c ("float") or both
    ("both") for the profile's method (or `method`); returns the paths written."""
    names = {"fixed": FIXED_SOURCES, "float": FLOAT_SOURCES,
             "both": FIXED_SOURCES + FLOAT_SOURCES}.get(variant)
    if names is None:
        raise ValueError(f"variant {variant!r}: one of fixed, float, both")
    if (method or profile.filter.method) == ODO_METHOD:
        if variant != "fixed":
            raise ValueError(f"variant {variant!r}: {ODO_METHOD} has no float C build (its "
                             "float reference is host/spec/gyro_odometry.py); use fixed")
        return write_odo_firmware_sources(profile, out_dir)
    return _write(Path(out_dir), names, filter_context(profile, method))


ODO_METHOD = "gyro-odometry"      # its core is odo_filter.c, behind the yf_* names
XFLOAT_SOURCES = ("xfloat.h", "xfloat.c")
ODO_SOURCES = ("odo_filter.h", "odo_filter.c")


def _write(out: Path, names: tuple[str, ...], context: dict,
           template: str | None = None) -> list[Path]:
    """Render each name (or the one `template` for them) into out; unchanged files stay."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name in names:
        path = out / name
        text = render(template or name, context)
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
        written.append(path)
    return written


def write_xfloat_sources(out_dir: str | Path) -> list[Path]:
    """Write xfloat.h/.c (no profile: the format is the same everywhere)."""
    from .context import xfloat_context

    return _write(Path(out_dir), XFLOAT_SOURCES, xfloat_context())


def write_odo_sources(profile: Profile, out_dir: str | Path, has_temp: bool = True
                      ) -> list[Path]:
    """Write odo_filter.h/.c (gyro-odometry's integer core) and the xfloat.h/.c it uses."""
    from .context import odo_context

    return (_write(Path(out_dir), ODO_SOURCES, odo_context(profile, has_temp))
            + write_xfloat_sources(out_dir))


def write_odo_firmware_sources(profile: Profile, out_dir: str | Path) -> list[Path]:
    """gyro-odometry's core for a firmware or library: yaw_filter.h/.c (the yf_* names
    over the of_* core), odo_filter.h/.c and xfloat.h/.c. The kit always reads TEMP_OUT, so the
    regressor is the profile's (temperature unless [filter] odo_regressor says time)."""
    out = Path(out_dir)
    context = {"source": profile.source}
    written = [*_write(out, ("yaw_filter.h",), context, template="yaw_filter_odo.h"),
               *_write(out, ("yaw_filter.c",), context, template="yaw_filter_odo.c")]
    return written + write_odo_sources(profile, out)
