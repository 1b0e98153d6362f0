"""Writing HDF5 objects through h5py's low-level calls, exactly as h5py 3's high-level calls
make them (the same arrays, HDF5 types, dataspaces and creation properties), with the types and
dataspaces made once per process: a result file has about 100 attributes, and h5py made two
types and a dataspace for each, which cost more than HDF5's writing of them."""

from __future__ import annotations

import h5py
import numpy as np
from h5py import h5a, h5d, h5g, h5p, h5s, h5t
from h5py._hl.base import array_for_new_object

#: HDF5 types (logical, and the in-memory one) by numpy dtype, and dataspaces by shape, made
#: once per process: HDF5 copies both into each attribute and dataset it creates
_HTYPES: dict[tuple[str, str], tuple[h5t.TypeID, h5t.TypeID]] = {}
_SPACES: dict[tuple[int, ...], h5s.SpaceID] = {}
_DCPL: list[h5p.PropDCID] = []  # the dataset creation properties, made once


def _types(dtype: np.dtype) -> tuple[h5t.TypeID, h5t.TypeID]:
    key = (dtype.str, repr(dtype.metadata))
    types = _HTYPES.get(key)
    if types is None:
        types = _HTYPES[key] = (h5t.py_create(dtype, logical=True), h5t.py_create(dtype))
    return types


def _space(shape: tuple[int, ...]) -> h5s.SpaceID:
    space = _SPACES.get(shape)
    if space is None:
        space = _SPACES[shape] = h5s.create_simple(shape)
    return space


class Attrs:
    """Writes attributes as ``obj.attrs[name] = value`` does (h5py 3's ``create``: the same
    array, HDF5 type, dataspace and value; an attribute of the same name replaced) through
    h5py's low-level calls, the types and dataspaces made once: a result file has about 100
    attributes, and h5py made two types and a dataspace for each, which cost more than
    HDF5's writing of it. ``obj`` is an h5py object or a low-level identifier; ``new``: the
    object was just made, so only a name written here before can exist."""

    __slots__ = ("_id", "_new", "_written")

    def __init__(self, obj: h5py.Group | h5py.Dataset | h5py.File | h5d.DatasetID,
                 new: bool = False) -> None:
        self._id = obj if isinstance(obj, h5d.DatasetID) else obj.id
        self._new = new
        self._written: set[str] = set()

    def __setitem__(self, name: str, value: object) -> None:
        data = array_for_new_object(value)
        dtype = data.dtype
        if dtype.subdtype is not None:  # an array type: h5py's own path
            obj = h5py.Dataset(self._id) if isinstance(self._id, h5d.DatasetID) else \
                h5py.Group(self._id) if isinstance(self._id, h5g.GroupID) else None
            if obj is None:
                raise TypeError(f"attribute {name!r}: an array type on {self._id!r}")
            obj.attrs[name] = value
            self._written.add(name)
            return
        types = _types(dtype)
        key = name.encode("utf8")
        if (not self._new or name in self._written) and h5a.exists(self._id, key):
            h5a.delete(self._id, key)
        attr = h5a.create(self._id, key, types[0], _space(data.shape))
        try:
            attr.write(data, mtype=types[1])
        except BaseException:
            attr.close()
            h5a.delete(self._id, key)
            raise
        attr.close()
        self._written.add(name)

    def update(self, values: dict[str, object]) -> None:
        for k, v in values.items():
            self[k] = v


def dataset(group: h5py.Group, name: str, data: object, **attrs: object) -> h5d.DatasetID:
    """``group.create_dataset(name, data=data)`` as h5py 3 makes it (the same array, HDF5 type,
    dataspace, creation properties: no chunks or filters, object times and attribute order
    not tracked unless h5py's config tracks order) through its low-level calls, and the
    attributes ``attrs`` (in this order) as :class:`Attrs` writes them."""
    arr = array_for_new_object(data)
    if not _DCPL:
        dcpl = h5p.create(h5p.DATASET_CREATE)
        dcpl.set_obj_track_times(False)
        dcpl.set_attr_creation_order(h5p.CRT_ORDER_TRACKED | h5p.CRT_ORDER_INDEXED
                                     if h5py.get_config().track_order else 0)
        _DCPL.append(dcpl)
    logical, memory = _types(arr.dtype)
    dsid = h5d.create(group.id, name.encode("utf8"), logical, _space(arr.shape), dcpl=_DCPL[0])
    dsid.write(h5s.ALL, h5s.ALL, arr, mtype=memory)
    if attrs:
        Attrs(dsid, new=True).update(attrs)
    return dsid


def strings(values) -> np.ndarray:
    return np.array(list(values), dtype=h5py.string_dtype())
