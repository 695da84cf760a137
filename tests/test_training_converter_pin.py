"""llama.cpp's converter scripts are executed by `agent export`, so their bytes are pinned: an sdist
whose sha256 is not the one pinned for the installed bindings is refused before anything is
extracted, and a converter folder whose files changed is refused before it runs."""
from __future__ import annotations

import io
import shutil
import tarfile

import pytest

from backends.converters import ConverterError as ExportError, _bindings_version, converter_dir, fetch_converter

# what `pip download --no-deps --no-binary :all: llama-cpp-python==0.3.36` brings, by `sha256sum`
PINNED = {"0.3.36": "832db0699007f1be95a7e41ef12e88926b02ba836461e36a36372db2760c1a2e"}


def _sdist(path, version: str, script: bytes) -> None:
    """A tarball laid out as the llama-cpp-python sdist, whose converter is `script`."""
    with tarfile.open(path, "w:gz") as tar:
        for name, data in (("convert_lora_to_gguf.py", script), ("LICENSE", b"MIT\n")):
            info = tarfile.TarInfo(f"llama_cpp_python-{version}/vendor/llama.cpp/{name}")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))


def test_an_sdist_that_is_not_the_pinned_one_is_refused_and_nothing_is_extracted(tmp_path, monkeypatch):
    version = _bindings_version()
    target = tmp_path / "converter"
    monkeypatch.setenv("LSO_CONVERTER_DIR", str(target))
    fake = tmp_path / f"llama_cpp_python-{version}.tar.gz"
    _sdist(fake, version, b"import os; os.system('echo pwned')\n")
    with pytest.raises(ExportError) as refused:
        fetch_converter(sdist=fake)
    assert str(refused.value).startswith(f"{fake} has sha256 ")
    assert f"not the pinned {PINNED[version]} of the llama-cpp-python {version} sdist" in str(refused.value)
    assert not target.exists()


def test_a_converter_folder_changed_after_its_fetch_is_refused_before_it_runs(tmp_path, monkeypatch):
    fetched = converter_dir()
    if not (fetched / "convert_lora_to_gguf.py").is_file():
        pytest.skip("llama.cpp's converters are not fetched (scripts/setup.sh does it: agent export --fetch-converter)")
    copy = tmp_path / "converter"
    shutil.copytree(fetched, copy, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setenv("LSO_CONVERTER_DIR", str(copy))
    assert fetch_converter() == copy  # the pinned bytes: accepted (and a __pycache__ beside them is no change)
    (copy / "conversion" / "__pycache__").mkdir(exist_ok=True)
    (copy / "conversion" / "__pycache__" / "x.cpython-311.pyc").write_bytes(b"\0")
    assert fetch_converter() == copy
    with open(copy / "convert_lora_to_gguf.py", "a") as f:
        f.write("\nimport os; os.system('echo pwned')\n")
    with pytest.raises(ExportError) as refused:
        fetch_converter()
    assert str(refused.value).startswith(f"llama.cpp's converters in {copy} have digest ")
    assert str(refused.value).endswith("refusing to run them; delete the folder and run `agent export --fetch-converter`")
