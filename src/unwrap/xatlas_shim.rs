//! What the xatlas-rs wrapper does not expose: xatlas's `SetPrint`, and the thread count of the
//! vendored copy's job scheduler (third_party/xatlas-rs/PATCHES.md).
//!
//! (xatlas-rs 0.1.3's pre-generated bindings name the C++ functions by their MSVC-mangled
//! symbols, `?Create@xatlas@@YAPEAUAtlas@1@XZ` and so on, while on Linux its bundled xatlas.cpp
//! has Itanium names (STACK.md). The vendored copy's bindings name the Itanium symbols on
//! non-MSVC targets (third_party/xatlas-rs/PATCHES.md). An earlier shim here exported the MSVC
//! names and forwarded them, but ELF linkers read `@` in a symbol name as a version marker, so
//! the link only held while rustc happened to put the caller and the shim in one object file.)

#![allow(non_snake_case)]

unsafe extern "C" {
    #[cfg_attr(target_env = "msvc", link_name = "?SetPrint@xatlas@@YAXP6AHPEBDZZ_N@Z")]
    #[cfg_attr(not(target_env = "msvc"), link_name = "_ZN6xatlas8SetPrintEPFiPKczEb")]
    fn xatlas_set_print(print: Option<unsafe extern "C" fn(*const i8, ...) -> i32>, verbose: bool);
    fn lumel_xatlas_set_threads(threads: u32);
}

/// xatlas prints diagnostics with printf to stdout by default, which would corrupt `--json`
/// output: turn it off.
pub fn silence() {
    unsafe { xatlas_set_print(None, false) }
}

/// How many threads xatlas runs its independent jobs on (each chart group's charts, then their
/// parameterisation) in atlases generated on the calling thread from now on; results do not
/// depend on it.
pub fn set_threads(threads: usize) {
    unsafe { lumel_xatlas_set_threads(threads.clamp(1, u32::MAX as usize) as u32) }
}
