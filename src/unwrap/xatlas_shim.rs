//! Link shim for xatlas-rs 0.1.3 on Linux.
//!
//! The crate's pre-generated bindings name the C++ functions by their MSVC-mangled symbols
//! (`?Create@xatlas@@YAPEAUAtlas@1@XZ`, …), but on Linux its bundled xatlas.cpp is compiled with
//! Itanium names (`_ZN6xatlas6CreateEv`, …), so the crate does not link (STACK.md). This module
//! exports the four MSVC names the wrapper uses and forwards each to the Itanium symbol. The
//! option structs are passed by value; both are larger than 16 bytes, so the SysV ABI passes
//! them in memory and a layout-identical `repr(C)` mirror forwards them unchanged.
//! Only compiled where the names differ (not on Windows).

#![allow(non_snake_case)]
#![cfg(not(target_env = "msvc"))]

use std::ffi::c_void;

#[repr(C)]
#[derive(Clone, Copy)]
pub struct ChartOptions {
    proxy_fit_metric_weight: f32,
    roundness_metric_weight: f32,
    straightness_metric_weight: f32,
    normal_seam_metric_weight: f32,
    texture_seam_metric_weight: f32,
    max_chart_area: f32,
    max_boundary_length: f32,
    max_threshold: f32,
    grow_face_count: u32,
    max_iterations: u32,
}

#[repr(C)]
#[derive(Clone, Copy)]
pub struct PackOptions {
    attempts: i32,
    texels_per_unit: f32,
    resolution: u32,
    max_chart_size: u32,
    block_align: bool,
    conservative: bool,
    padding: u32,
}

type ParamFn = Option<unsafe extern "C" fn(*const f32, *mut f32, u32, *const u32, u32, bool)>;
type ProgressFn = Option<unsafe extern "C" fn(i32, i32, *mut c_void)>;

unsafe extern "C" {
    #[link_name = "_ZN6xatlas6CreateEv"]
    fn itanium_create() -> *mut c_void;
    #[link_name = "_ZN6xatlas7DestroyEPNS_5AtlasE"]
    fn itanium_destroy(atlas: *mut c_void);
    #[link_name = "_ZN6xatlas7AddMeshEPNS_5AtlasERKNS_8MeshDeclE"]
    fn itanium_add_mesh(atlas: *mut c_void, decl: *const c_void) -> i32;
    #[link_name = "_ZN6xatlas8GenerateEPNS_5AtlasENS_12ChartOptionsEPFvPKfPfjPKjjbENS_11PackOptionsEPFvNS_16ProgressCategory4EnumEiPvESD_"]
    fn itanium_generate(
        atlas: *mut c_void,
        chart: ChartOptions,
        param: ParamFn,
        pack: PackOptions,
        progress: ProgressFn,
        user: *mut c_void,
    );
}

#[unsafe(export_name = "?Create@xatlas@@YAPEAUAtlas@1@XZ")]
pub extern "C" fn shim_create() -> *mut c_void {
    unsafe { itanium_create() }
}

#[unsafe(export_name = "?Destroy@xatlas@@YAXPEAUAtlas@1@@Z")]
pub extern "C" fn shim_destroy(atlas: *mut c_void) {
    unsafe { itanium_destroy(atlas) }
}

#[unsafe(export_name = "?AddMesh@xatlas@@YA?AW4Enum@AddMeshError@1@PEAUAtlas@1@AEBUMeshDecl@1@@Z")]
pub extern "C" fn shim_add_mesh(atlas: *mut c_void, decl: *const c_void) -> i32 {
    unsafe { itanium_add_mesh(atlas, decl) }
}

#[unsafe(export_name = "?Generate@xatlas@@YAXPEAUAtlas@1@UChartOptions@1@P6AXPEBMPEAMIPEBII_N@ZUPackOptions@1@P6AXW4Enum@ProgressCategory@1@HPEAX@Z9@Z")]
pub extern "C" fn shim_generate(
    atlas: *mut c_void,
    chart: ChartOptions,
    param: ParamFn,
    pack: PackOptions,
    progress: ProgressFn,
    user: *mut c_void,
) {
    unsafe { itanium_generate(atlas, chart, param, pack, progress, user) }
}

unsafe extern "C" {
    #[link_name = "_ZN6xatlas8SetPrintEPFiPKczEb"]
    fn itanium_set_print(print: Option<unsafe extern "C" fn(*const i8, ...) -> i32>, verbose: bool);
}

/// xatlas prints diagnostics with printf to stdout by default, which would corrupt `--json`
/// output: turn it off (the wrapper does not expose SetPrint).
pub fn silence() {
    unsafe { itanium_set_print(None, false) }
}
