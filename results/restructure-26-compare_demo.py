"""Compare two `make demo` output folders array by array.

Every HDF5 file (oprl's .h5 files and the Minari folders' main_data.hdf5) is walked with
h5py: each dataset must have the same path, dtype, shape and bytes (ndarray.tobytes(), so NaN
and -0.0 count too; object (string) arrays by value), except labels.h5's `time` (when each
answer was given: the clock). Attributes are compared as well but only reported: provenance attributes
(created time, command, inputs with their SHA-256 of files that name the output folder,
host, ...) differ between two runs by design. Other files (PNG/GIF renders, JSON) are compared
byte for byte, JSON after parsing."""
import json, sys
from pathlib import Path
import h5py, numpy as np

a, b = Path(sys.argv[1]), Path(sys.argv[2])
n_arrays = n_bytes = 0
bad = []
attr_diffs = {}
def walk(f):
    out = {}
    f.visititems(lambda name, obj: out.__setitem__(name, obj) if isinstance(obj, h5py.Dataset) else None)
    return out
def attrs(obj):
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in obj.attrs.items()}
files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
if files_a != files_b:
    bad.append(f"file lists differ: only before {sorted(set(files_a)-set(files_b))}, only after {sorted(set(files_b)-set(files_a))}")
for rel in files_a:
    pa, pb = a / rel, b / rel
    if not pb.exists():
        continue
    if rel.suffix in (".h5", ".hdf5"):
        with h5py.File(pa, "r") as fa, h5py.File(pb, "r") as fb:
            da, db = walk(fa), walk(fb)
            if sorted(da) != sorted(db):
                bad.append(f"{rel}: dataset names differ {sorted(set(da) ^ set(db))}")
            for name in sorted(set(da) & set(db)):
                xa, xb = da[name][()], db[name][()]
                xa, xb = np.asarray(xa), np.asarray(xb)
                n_arrays += 1
                n_bytes += xa.nbytes
                if name == "time" and rel.name == "labels.h5":
                    attr_diffs.setdefault("(labels `time`: wall-clock time of each answer)",
                                          []).append(f"{rel}:{name}")
                    continue
                same = (xa.dtype == xb.dtype and xa.shape == xb.shape and
                        (xa.tolist() == xb.tolist() if xa.dtype == object
                         else xa.tobytes() == xb.tobytes()))
                if not same:
                    bad.append(f"{rel}:{name}: differs (dtype {xa.dtype}/{xb.dtype}, shape {xa.shape}/{xb.shape})")
            for name, oa, ob in [("/", fa, fb)] + [(n, da[n], db[n]) for n in sorted(set(da) & set(db))]:
                A, B = attrs(oa), attrs(ob)
                for k in sorted(set(A) | set(B)):
                    if str(A.get(k)) != str(B.get(k)):
                        attr_diffs.setdefault(k, []).append(f"{rel}:{name}")
    elif rel.suffix == ".json":
        if json.loads(pa.read_text()) != json.loads(pb.read_text()):
            attr_diffs.setdefault("(json content)", []).append(str(rel))
    else:
        n_bytes += pa.stat().st_size
        if pa.read_bytes() != pb.read_bytes():
            bad.append(f"{rel}: bytes differ")
print(f"{len(files_a)} files, {n_arrays} HDF5 datasets ({n_bytes:,} bytes of arrays and other files) compared")
print("attributes that differ (reported, not failures):")
for k, where in sorted(attr_diffs.items()):
    print(f"  {k}: {len(where)} places, e.g. {where[0]}")
print("DIFFERENCES:" if bad else "IDENTICAL: every dataset array and every non-HDF5, non-JSON file is bit-identical")
for x in bad:
    print("  ", x)
sys.exit(1 if bad else 0)
