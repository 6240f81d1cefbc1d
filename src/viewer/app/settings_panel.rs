//! The panel's settings: save the race's knobs to a file, load a file and fly it from the start,
//! and copy the `fly` command line that flies the same race — so what is tuned in the window
//! outlives it, and `fly --config` (or the command) flies it again, headless.

use std::path::Path;

use eframe::egui;

use super::RaceApp;
use crate::setup::knobs::{KnobFile, Knobs};
use crate::setup::shell_words;
use crate::track::Track;
use crate::viewer::ViewerError;

impl RaceApp {
    /// Save settings… / Load settings… on the file named in the field, and Copy as command.
    pub(super) fn settings_panel(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            let label = ui.label("settings file");
            ui.text_edit_singleline(&mut self.settings_path)
                .labelled_by(label.id);
        });
        ui.horizontal(|ui| {
            let path = std::path::PathBuf::from(self.settings_path.trim());
            if ui.button("Save settings…").clicked() {
                self.settings_message = Some(match self.save_settings(&path) {
                    Ok(()) => format!("saved {}", path.display()),
                    Err(e) => e.to_string(),
                });
            }
            if ui.button("Load settings…").clicked() {
                self.settings_message = Some(match self.load_settings(&path) {
                    Ok(()) => format!("flying {} from the start", path.display()),
                    Err(e) => e.to_string(),
                });
            }
            if ui.button("Copy as command").clicked() {
                let command = self.fly_command();
                ui.ctx().copy_text(command.clone());
                self.settings_message = Some(command);
            }
        });
        if self.settings_unsaved() {
            ui.colored_label(egui::Color32::YELLOW, "unsaved settings");
        }
        if let Some(message) = &self.settings_message {
            ui.add(egui::Label::new(egui::RichText::new(message).monospace()).wrap());
        }
    }

    /// Whether the race's knobs differ from those last saved or loaded (or started with).
    #[must_use]
    pub fn settings_unsaved(&self) -> bool {
        Knobs::from_settings(&self.settings()) != self.settings_saved
    }

    /// Writes the race's knobs to `path` (atomically), as `fly --config` reads them.
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn save_settings(&mut self, path: &Path) -> Result<(), ViewerError> {
        let knobs = Knobs::from_settings(&self.settings());
        knobs
            .save(path)
            .map_err(|e| ViewerError::Input(e.to_string()))?;
        self.settings_saved = knobs;
        Ok(())
    }

    /// Reads the settings file `path` and flies a new race with it from the start; on any
    /// refusal (a bad file, an objective the solver cannot fly) the race goes on unchanged.
    ///
    /// # Errors
    /// The file is unreadable or invalid (its line and key named), or its settings cannot fly.
    pub fn load_settings(&mut self, path: &Path) -> Result<(), ViewerError> {
        let knobs = Knobs::load(path).map_err(|e| ViewerError::Input(e.to_string()))?;
        let settings = knobs
            .settings()
            .map_err(|e| ViewerError::Input(format!("{}: {e}", path.display())))?;
        self.fly_settings(&settings)?;
        self.settings_saved = Knobs::from_settings(&self.settings());
        Ok(())
    }

    /// The `fly` command line that flies this race: its track (by name when it is the built-in
    /// one, else the editor's file), its reference file when one was given, the backend the panel
    /// chose, and every knob.
    #[must_use]
    pub fn fly_command(&self) -> String {
        let builtin = Track::resolve(&self.track.name).is_ok_and(|t| t == self.track);
        let track = if builtin {
            self.track.name.clone()
        } else {
            self.editor.path.clone()
        };
        let backend = if self.on_cpu { "cpu" } else { "gpu" };
        let mut argv: Vec<String> = ["fly", "--track", &track, "--backend", backend]
            .map(str::to_owned)
            .into();
        if let Some(file) = &self.reference_file {
            argv.extend(["--reference".to_owned(), file.display().to_string()]);
        }
        argv.extend(Knobs::from_settings(&self.settings()).args());
        format!("mppi-racing {}", shell_words(&argv))
    }
}
