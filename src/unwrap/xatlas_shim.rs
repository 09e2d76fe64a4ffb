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

use std::ffi::c_void;

unsafe extern "C" {
    #[cfg_attr(target_env = "msvc", link_name = "?SetPrint@xatlas@@YAXP6AHPEBDZZ_N@Z")]
    #[cfg_attr(not(target_env = "msvc"), link_name = "_ZN6xatlas8SetPrintEPFiPKczEb")]
    fn xatlas_set_print(print: Option<unsafe extern "C" fn(*const i8, ...) -> i32>, verbose: bool);
    #[cfg_attr(
        target_env = "msvc",
        link_name = "?SetRealloc@xatlas@@YAXP6APEAXPEAX_K@Z@Z"
    )]
    #[cfg_attr(
        not(target_env = "msvc"),
        link_name = "_ZN6xatlas10SetReallocEPFPvS0_mE"
    )]
    fn xatlas_set_realloc(realloc: unsafe extern "C" fn(*mut c_void, usize) -> *mut c_void);
    fn lumel_xatlas_set_threads(threads: u32);
}

/// Once per process, before any atlas exists (every atlas is made after calling this):
/// xatlas's printing turned off and its allocations handed to mimalloc.
///
/// xatlas prints diagnostics with printf to stdout by default, which would corrupt `--json`
/// output. It allocates through one `realloc`-like function (size 0 frees), by default the C
/// library's, whose chart threads grew and trimmed their malloc arenas (`mprotect`) and faulted
/// the pages in afresh; with mimalloc, which keeps freed memory per thread for reuse, zdm2's
/// cold bake spent 1.21 → 0.96 s in the kernel (medians of six runs, session 16, before xatlas's
/// hash tables were sized to each mesh). The allocator must be set before any atlas exists, or
/// a block would be freed by an allocator other than its own: two tests that made atlases
/// before the first call, while another test made the call, crashed the test binary.
pub fn prepare() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| unsafe {
        xatlas_set_print(None, false);
        xatlas_set_realloc(mi_realloc_or_free);
    })
}

/// `realloc` semantics as xatlas uses them: size 0 frees and returns null (mimalloc's own
/// `mi_realloc(p, 0)` would hand back a minimal block, which xatlas would never free).
unsafe extern "C" fn mi_realloc_or_free(ptr: *mut c_void, size: usize) -> *mut c_void {
    unsafe {
        if size == 0 {
            libmimalloc_sys::mi_free(ptr);
            std::ptr::null_mut()
        } else {
            libmimalloc_sys::mi_realloc(ptr, size)
        }
    }
}

/// How many threads xatlas runs its independent jobs on (building a mesh's chart groups as it is
/// added, each group's charts, then their parameterisation) for calls on the calling thread
/// from now on; results do not depend on it.
pub fn set_threads(threads: usize) {
    unsafe { lumel_xatlas_set_threads(threads.clamp(1, u32::MAX as usize) as u32) }
}
