//! `lumel`: parse the command line and hand it to [`lumel::cli`].
use clap::Parser;

fn main() {
    // Mesa's Vulkan drivers warn on every adapter query when XDG_RUNTIME_DIR is unset (CI, cron
    // jobs); set it before any thread exists, while changing the environment is still sound.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir()) };
    }
    // Huge pages for the bake's bulk buffers only (lumel::memory).
    lumel::memory::allow_advised();
    let cli = lumel::cli::Cli::parse();
    std::process::exit(lumel::cli::run(cli));
}
