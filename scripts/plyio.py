"""Reads the vertices of a PLY (binary little endian, as iternet writes by default, or ASCII)
into a numpy structured array: one field per vertex property (x, y, z, red, green, blue,
label, view, ...). Shared by the diagnostic scripts; needs numpy."""
import numpy as np

TYPES = {"float": "f4", "float32": "f4", "double": "f8", "uchar": "u1", "uint8": "u1",
         "ushort": "u2", "int": "i4"}


def read_ply(path):
    with open(path, "rb") as f:
        props, n, fmt = [], 0, None
        while True:
            line = f.readline().decode().strip()
            if line.startswith("format"):
                fmt = line.split()[1]
            elif line.startswith("element vertex"):
                n = int(line.split()[2])
            elif line.startswith("property"):
                _, kind, name = line.split()
                props.append((name, "<" + TYPES[kind]))
            elif line == "end_header":
                break
        dtype = np.dtype(props)
        if fmt == "ascii":
            rows = np.loadtxt(f, max_rows=n, ndmin=2)
            out = np.zeros(n, dtype)
            for i, (name, _) in enumerate(props):
                out[name] = rows[:, i]
            return out
        return np.frombuffer(f.read(n * dtype.itemsize), dtype, count=n)
