"""Numpy array fields for pydantic messages: dtype and shape checked on every validation.

Arrays stay numpy in Python (zero-copy through the binary codec) and become nested lists in JSON.
"""

from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import GetCoreSchemaHandler, GetJsonSchemaHandler
from pydantic_core import PydanticCustomError, core_schema

#: dtypes that may cross the bus; anything else (object, void, strings) is refused on decode.
ALLOWED_DTYPES = frozenset(
    np.dtype(name).str
    for name in (
        "bool",
        "uint8",
        "int8",
        "uint16",
        "int16",
        "uint32",
        "int32",
        "uint64",
        "int64",
        "float16",
        "float32",
        "float64",
    )
)


class Array:
    """Annotation for an ndarray field: ``Annotated[np.ndarray, Array(("float32",), shape=(None, 3))]``.

    ``shape`` entries are fixed sizes or None (any size); ``finite=True`` rejects NaN and inf.
    A numpy input must already have an allowed dtype (no silent casts: a uint16 depth sent where
    float32 is expected is an error). A list input (from JSON) is converted to the first dtype.
    """

    def __init__(self, dtypes: Sequence[str], shape: Sequence[int | None], *, finite: bool = False):
        self.dtypes = tuple(np.dtype(d) for d in dtypes)
        self.shape = tuple(shape)
        self.finite = finite

    def describe(self) -> str:
        dims = ", ".join("N" if d is None else str(d) for d in self.shape)
        names = " or ".join(d.name for d in self.dtypes)
        return f"{names} array of shape ({dims}){', finite' if self.finite else ''}"

    def validate(self, value: Any) -> np.ndarray:
        if isinstance(value, np.ndarray):
            array = value
            if array.dtype not in self.dtypes:
                raise PydanticCustomError(
                    "array_dtype",
                    "expected dtype {expected}, got {got}",
                    {"expected": "/".join(d.name for d in self.dtypes), "got": array.dtype.name},
                )
        elif isinstance(value, list | tuple):
            try:
                array = np.asarray(value, dtype=self.dtypes[0])
            except (TypeError, ValueError) as error:
                raise PydanticCustomError(
                    "array_value",
                    "not a numeric {dtype} array: {error}",
                    {"dtype": self.dtypes[0].name, "error": str(error)},
                ) from None
        else:
            raise PydanticCustomError(
                "array_type", "expected an array, got {got}", {"got": type(value).__name__}
            )
        if array.ndim != len(self.shape) or any(
            want is not None and got != want
            for want, got in zip(self.shape, array.shape, strict=True)
        ):
            raise PydanticCustomError(
                "array_shape",
                "expected shape {expected}, got {got}",
                {"expected": self.describe(), "got": str(tuple(array.shape))},
            )
        if self.finite and array.dtype.kind == "f" and not np.isfinite(array).all():
            raise PydanticCustomError("array_finite", "array contains NaN or inf", {})
        return array

    @staticmethod
    def serialize(value: np.ndarray, info: core_schema.SerializationInfo) -> Any:
        if info.mode == "json":
            return value.tolist()
        return value

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> core_schema.CoreSchema:
        return core_schema.no_info_plain_validator_function(
            self.validate,
            serialization=core_schema.plain_serializer_function_ser_schema(
                self.serialize, info_arg=True
            ),
        )

    def __get_pydantic_json_schema__(
        self, schema: core_schema.CoreSchema, handler: GetJsonSchemaHandler
    ) -> dict:
        nested: dict[str, Any] = {"type": "number"}
        for _ in self.shape:
            nested = {"type": "array", "items": nested}
        nested["x-dtype"] = [d.name for d in self.dtypes]
        nested["x-shape"] = [d if d is not None else -1 for d in self.shape]
        nested["description"] = (
            f"{self.describe()}; binary: raw bytes in the payload's tail, JSON: nested lists"
        )
        return nested
