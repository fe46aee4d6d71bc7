//! The settings page (`docs/settings.md`) documents every setting the code has.

use clap::CommandFactory;

#[derive(clap::Parser)]
struct Serve {
    #[command(flatten)]
    args: tactician::config::ServeArgs,
}

#[test]
fn the_settings_page_lists_every_serve_setting_with_its_variable() {
    let page =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/settings.md")).unwrap();
    let command = Serve::command();
    let mut missing = Vec::new();
    for arg in command.get_arguments() {
        let Some(long) = arg.get_long() else { continue };
        let env = arg
            .get_env()
            .map(|e| e.to_string_lossy().to_string())
            .unwrap_or_default();
        let row = format!("| `--{long}` | `{env}` |");
        if !page.contains(&row) {
            missing.push(row);
        }
    }
    assert!(
        missing.is_empty(),
        "docs/settings.md settings table lacks: {missing:?}"
    );
}
