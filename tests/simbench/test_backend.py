import pytest

from simbench import backend


def test_version_parsing():
    assert backend._llvm_version("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15
    assert backend._llvm_version("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert backend._llvm_version("/usr/lib/llvm-17/lib/libLLVM.so") == 17


def test_missing_path_in_env_says_what_to_install(monkeypatch):
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/nonexistent/libLLVM-19.so")
    with pytest.raises(backend.BackendError, match="libllvm19"):
        backend.find_libllvm()


def test_too_old_llvm_is_refused(monkeypatch, tmp_path):
    old = tmp_path / "libLLVM-15.so.1"
    old.write_bytes(b"")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(old))
    with pytest.raises(backend.BackendError, match="LLVM 15"):
        backend.find_libllvm()
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH")
    monkeypatch.setattr(backend, "_candidates", lambda: [str(old)])
    with pytest.raises(backend.BackendError, match="apt-get install -y libllvm19"):
        backend.find_libllvm()


def test_newest_suitable_llvm_is_chosen(monkeypatch, tmp_path):
    paths = []
    for name in ("libLLVM-14.so.1", "libLLVM-16.so.1", "libLLVM.so.19.1", "libLLVM-15.so.1"):
        (tmp_path / name).write_bytes(b"")
        paths.append(str(tmp_path / name))
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(backend, "_candidates", lambda: paths)
    path, v = backend.find_libllvm()
    assert v == 19 and path.endswith("libLLVM.so.19.1")


def test_the_variant_in_use_is_a_cpu_or_gpu_ad_variant():
    pytest.importorskip("mitsuba")
    v = backend.init()
    assert v in ("llvm_ad_mono", "cuda_ad_mono")
