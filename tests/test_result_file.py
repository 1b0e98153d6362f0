"""Every dataset of a result file says what its columns are and in which unit, exactly."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from kbplan.cli import app
from kbplan.crane import symbolic as sym

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper_ipopt_comparison.yaml"


def _coord_unit(name: str) -> str:
    """Independent of the writer: strokes (d4, d6, d8) are lengths, the rest angles."""
    base = name.removesuffix("_dot")
    u = "m" if base.startswith("d") else "rad"
    return f"{u}/s" if name.endswith("_dot") else u


def _control_unit(i: int) -> str:
    """A generalized force on an angle is a torque, on a stroke a force."""
    return "N m" if _coord_unit(sym.Q_NAMES[sym.U_COORD[i]]) == "rad" else "N"


@pytest.fixture(scope="module")
def result_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rf") / "r.h5"
    res = CliRunner().invoke(app, ["compare", "ddp", "ipopt", "-s", str(SCENARIO),
                                   "--no-plots", "--quiet", "--out", str(out)])
    assert res.exit_code in (0, 3), res.output
    return out


def _datasets(f: h5py.File) -> dict[str, h5py.Dataset]:
    out: dict[str, h5py.Dataset] = {}
    f.visititems(lambda k, v: out.update({k: v}) if isinstance(v, h5py.Dataset) else None)
    return out


def _strs(a) -> list[str]:
    return [x.decode() if isinstance(x, bytes) else str(x) for x in np.asarray(a).reshape(-1)]


def test_every_dataset_has_units_and_every_column_a_name(result_file: Path) -> None:
    with h5py.File(result_file, "r") as f:
        assert "z up" in f.attrs["frame"]
        n_obs = len(f.attrs["obstacle_names"])
        for key, ds in _datasets(f).items():
            assert "units" in ds.attrs, key
            units = np.asarray(ds.attrs["units"])
            if units.ndim:
                assert units.shape == ds.shape[-units.ndim:], key
            columned = ds.ndim >= 2 or key.split("/")[-1] in (
                "u_min", "u_max", "start", "goal", "radius")
            if columned:
                names = _strs(ds.attrs["names"])
                assert len(names) == ds.shape[-1], key
                assert len(set(names)) == len(names), key
            if ds.ndim == 3:
                assert len(_strs(ds.attrs["row_names"])) == ds.shape[1], key
        assert n_obs >= 1
        for run in _strs(f.attrs["runs"]):
            assert _strs(f[run]["clearance"].attrs["names"]) == _strs(f.attrs["obstacle_names"])
            assert _strs(f[run]["payload"].attrs["names"]) == ["x", "y", "z"]


def test_units_are_exact(result_file: Path) -> None:
    with h5py.File(result_file, "r") as f:
        want_u = [_control_unit(i) for i in range(sym.NU)]
        assert want_u[0] == "N m"  # the slew torque
        for k in ("u_min", "u_max"):
            assert _strs(f["limits"][k].attrs["units"]) == want_u
            assert _strs(f["limits"][k].attrs["names"]) == list(sym.U_NAMES)
        g = f["ddp"]
        assert _strs(g["u"].attrs["units"]) == want_u
        assert _strs(g["x"].attrs["units"]) == [_coord_unit(n) for n in sym.X_NAMES]
        gu = np.asarray(g["gains"].attrs["units"]).astype(str)
        assert gu.shape == (sym.NU, sym.NX)
        for i in range(sym.NU):
            for j, xn in enumerate(sym.X_NAMES):
                xu = _coord_unit(xn)
                assert gu[i, j] == (f"{want_u[i]}/({xu})" if "/" in xu else f"{want_u[i]}/{xu}")
        assert g["u"].attrs["hold"] in ("zoh", "foh")


ATTR_VALUES = {
    "float": 1.25, "nan": float("nan"), "np_float": np.float64(-3.5), "int": 7,
    "np_int": np.int64(-2), "bool": True, "np_bool": np.bool_(False), "text": "converged",
    "empty_text": "", "unicode": "Überlast ±5 mm", "long_text": "x" * 5000,
    "floats": np.array([1.0, 2.5, np.inf]), "matrix": np.arange(6.0).reshape(2, 3),
    "ints": np.array([1, 2, 3], dtype=np.int64), "strings": np.array(["a", "bc"],
                                                                      dtype=h5py.string_dtype()),
    "no_strings": np.array([], dtype=h5py.string_dtype()),
    "units": np.array([["N/m", "N s/m"], ["1", "rad"]], dtype=object).astype(
        h5py.string_dtype()),
    "ascii_strings": np.array([b"ab", b"c"], dtype=h5py.string_dtype("ascii")),
    "fixed_bytes": np.bytes_(b"abc"), "string_list": ["p", "q"], "float_list": [0.5, 1.5],
}


def _attribute_record(obj, name):
    aid = obj.attrs.get_id(name)
    v = obj.attrs[name]
    tid = aid.get_type()
    cset = tid.get_cset() if tid.get_class() == h5py.h5t.STRING else None  # H5Tequal ignores it
    return (tid.get_class(), cset, aid.dtype, aid.shape,
            aid.get_space().get_simple_extent_type(), type(v), np.asarray(v).tolist())


def test_fast_attribute_writer_stores_what_h5py_stores(tmp_path: Path) -> None:
    """``_Attrs(obj)[k] = v`` (low-level calls, types and dataspaces made once) stores every
    kind of value the result file has exactly as ``obj.attrs[k] = v``: the HDF5 type (class,
    character set, equal type), dataspace, shape and the value read back; writing a name
    again replaces it, as h5py does; twice in a row (the cached types and dataspaces
    reused)."""
    from kbplan.io.h5write import Attrs as _Attrs

    with h5py.File(tmp_path / "a.h5", "w") as f:
        for obj_name in ("h5py", "fast"):
            g = f.create_group(obj_name)
            ds = g.create_dataset("d", data=np.zeros(3))
            for target in (g, ds):
                put = target.attrs if obj_name == "h5py" else _Attrs(target)
                for _ in range(2):
                    for k, v in ATTR_VALUES.items():
                        put[k] = v
                put["float"] = "now a string"  # replaced, with its new type
        for path in ("", "/d"):
            a, b = f["h5py" + path], f["fast" + path]
            assert sorted(a.attrs) == sorted(b.attrs) == sorted(ATTR_VALUES)
            for k in ATTR_VALUES:
                ra, rb = _attribute_record(a, k), _attribute_record(b, k)
                assert ra[:6] == rb[:6], k
                np.testing.assert_array_equal(np.asarray(a.attrs[k]), np.asarray(b.attrs[k]))
                assert a.attrs.get_id(k).get_type().equal(b.attrs.get_id(k).get_type()), k
            assert b.attrs["float"] == "now a string"


DATASET_VALUES = {
    "floats": np.array([1.0, -2.5, np.nan, np.inf]), "matrix": np.arange(12.0).reshape(3, 4),
    "cube": np.linspace(0, 1, 24).reshape(2, 3, 4), "scalar": np.array(0.75),
    "no_rows": np.zeros((0, 4)), "ints": np.array([3, -1], dtype=np.int64),
    "bools": np.array([True, False]), "strings": np.array(["sphere", "box"],
                                                            dtype=h5py.string_dtype()),
    "float_list": [0.5, 1.5], "int_scalar": 4,
}


def _value(v) -> object:
    """A value to compare exactly: a number array's bytes (NaN equals NaN), else its list."""
    v = np.asarray(v)
    return v.tobytes() if v.dtype.kind in "biuf" else v.tolist()


def _object_record(f: h5py.File, name: str) -> tuple:
    """What a dataset is in the file: its link's character set, HDF5 type (encoded, and the
    character set H5Tequal ignores), dataspace (encoded), creation properties (layout, fill
    value and time, allocation time, object times, attribute order), value and attributes
    (each with its record)."""
    ds = f[name]
    tid, pl = ds.id.get_type(), ds.id.get_create_plist()
    cset = tid.get_cset() if tid.get_class() == h5py.h5t.STRING else None
    return (f.id.links.get_info(name.encode()).cset, tid.encode(), cset,
            ds.id.get_space().encode(), pl.get_layout(), pl.get_fill_time(),
            pl.get_alloc_time(), pl.get_obj_track_times(), pl.get_attr_creation_order(),
            repr(ds.fillvalue), ds.dtype, ds.shape, _value(ds[()]),
            sorted(ds.attrs), [_attribute_record(ds, k)[:6] for k in sorted(ds.attrs)])


def test_fast_dataset_writer_stores_what_h5py_stores(tmp_path: Path) -> None:
    """``_dataset(group, name, data, **attrs)`` (low-level calls) stores every kind of array
    the result file has exactly as ``group.create_dataset(name, data=data)`` with
    ``ds.attrs[k] = v``: link, type, dataspace, creation properties, value, attributes; an
    attribute given again by name is replaced; twice (the cached types reused)."""
    from kbplan.io.h5write import Attrs as _Attrs
    from kbplan.io.h5write import dataset as _dataset

    with h5py.File(tmp_path / "d.h5", "w") as f:
        for rep in range(2):
            a, b = f.create_group(f"h5py{rep}"), f.create_group(f"fast{rep}")
            for k, v in DATASET_VALUES.items():
                ds = a.create_dataset(k, data=v)
                ds.attrs["units"] = "m"
                ds.attrs["names"] = np.array(["x", "y"], dtype=h5py.string_dtype())
                ds.attrs["units"] = 3.5  # replaced
                names = np.array(["x", "y"], dtype=h5py.string_dtype())
                if rep == 0:
                    dsid = _dataset(b, k, v, units="m", names=names)
                    _Attrs(dsid)["units"] = 3.5  # an existing object's attribute replaced
                else:
                    w = _Attrs(_dataset(b, k, v), new=True)
                    w["units"], w["names"], w["units"] = "m", names, 3.5  # its own replaced
            for k in DATASET_VALUES:
                ra, rb = _object_record(f, f"h5py{rep}/{k}"), _object_record(f, f"fast{rep}/{k}")
                assert ra == rb, k
                assert f[f"h5py{rep}/{k}"].id.get_type().equal(f[f"fast{rep}/{k}"].id.get_type())
        assert f["fast1/floats"].attrs["units"] == 3.5


def test_result_in_memory_is_the_file_written(tmp_path: Path, result_file: Path) -> None:
    """``result_bytes`` (the HDF5 file made in memory, as a sweep case sends it) holds every
    group, dataset and attribute ``write_result`` writes, with the same records."""
    from kbplan.io.result import read_result, result_bytes, write_result

    res = read_result(result_file)
    write_result(res, tmp_path / "disk.h5")
    (tmp_path / "mem.h5").write_bytes(result_bytes(res))
    with h5py.File(tmp_path / "disk.h5") as a, h5py.File(tmp_path / "mem.h5") as b:
        names_a: list[str] = []
        names_b: list[str] = []
        a.visit(names_a.append)
        b.visit(names_b.append)
        assert names_a == names_b and len(names_a) > 30
        for obj in ["/", *names_a]:
            ga, gb = a[obj], b[obj]
            assert sorted(ga.attrs) == sorted(gb.attrs), obj
            for k in ga.attrs:
                assert _attribute_record(ga, k) == _attribute_record(gb, k), (obj, k)
            if isinstance(ga, h5py.Dataset):
                assert _object_record(a, obj) == _object_record(b, obj), obj
