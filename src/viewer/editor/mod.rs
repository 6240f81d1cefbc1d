//! The track editor: the track being edited next to the one last saved (unsaved changes, and a
//! prompt before they are dropped), undo and redo, gate selection, add / delete / reorder, the
//! start pose, moving and turning gates by dragging them in the viewport, validation shown at
//! once, atomic save and open of RON files, and a replan of the reference on a background thread
//! with progress. The window shows it as a panel ([`TrackEditor::ui`]); the
//! operations are plain methods so tests drive them without a window.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver};

use eframe::egui;

use crate::model::QuadParams;
use crate::reference::{self, PlanError, PlanProblem, PlanSettings, Trajectory};
use crate::track::{Gate, Track, TrackError};

/// Distance of a new gate beyond the selected (or last) one, along its heading, m.
const NEW_GATE_SPACING_M: f64 = 4.0;
/// Edits the editor can undo; the oldest are forgotten beyond.
const UNDO_DEPTH: usize = 200;

/// What the panel asks the window to do.
#[derive(Clone, Debug, PartialEq)]
pub enum EditorAction {
    /// Nothing.
    None,
    /// Race the edited track from the start (the edit is valid).
    Fly,
    /// A replan finished: fly the reference-based objectives against this trajectory.
    Reference(Box<Trajectory>),
}

/// A replan in progress on its own thread.
struct Replan {
    progress: Receiver<ReplanMessage>,
    /// SQP iteration reached and the limit.
    iteration: (usize, usize),
    total_time_s: f64,
}

enum ReplanMessage {
    Progress(reference::PlanProgress),
    /// The trajectory, and whether it was continued from the reference.
    Done(Result<(Trajectory, bool), String>),
}

/// `problem` planned from `from` when that passes its waypoints, afresh otherwise; the plan, and
/// whether it was continued from `from`.
fn plan_from_or_afresh(
    problem: &PlanProblem,
    settings: &PlanSettings,
    from: Option<&Trajectory>,
    report: &mut dyn FnMut(reference::PlanProgress),
) -> Result<(reference::Plan, bool), PlanError> {
    match from.map(|from| reference::plan_from(problem, settings, from, &mut *report)) {
        Some(Err(PlanError::WarmStart(_))) | None => {
            reference::plan(problem, settings, report).map(|plan| (plan, false))
        }
        Some(warm) => warm.map(|plan| (plan, true)),
    }
}

/// The editor's state.
pub struct TrackEditor {
    /// The track being edited.
    pub track: Track,
    /// The track as last opened or saved: the edit is unsaved while they differ.
    saved: Track,
    /// The file the track is saved to and opened from.
    pub path: String,
    /// The gate being edited.
    pub selected: Option<usize>,
    /// A failed save or open, or the last replan's outcome.
    pub message: Option<String>,
    /// An open was asked for while the edit is unsaved: the panel asks first.
    confirm_open: bool,
    replan: Option<Replan>,
    /// The track as of the last settled edit ([`TrackEditor::settle`]), and the ones before it
    /// (newest last) and those undone (next redo last).
    settled: Track,
    undo: Vec<Track>,
    redo: Vec<Track>,
}

impl TrackEditor {
    /// Editing `track`, saved to `path`.
    #[must_use]
    pub fn new(track: &Track, path: impl Into<String>) -> Self {
        Self {
            track: track.clone(),
            saved: track.clone(),
            path: path.into(),
            selected: None,
            message: None,
            confirm_open: false,
            replan: None,
            settled: track.clone(),
            undo: Vec::new(),
            redo: Vec::new(),
        }
    }

    /// Ends an edit: the changes since the last call become one step to undo. The window calls
    /// it whenever no pointer button is held and no field has the keyboard, so that a drag or
    /// a typed number is one step.
    pub fn settle(&mut self) {
        if self.track != self.settled {
            let before = std::mem::replace(&mut self.settled, self.track.clone());
            self.undo.push(before);
            if self.undo.len() > UNDO_DEPTH {
                self.undo.remove(0);
            }
            self.redo.clear();
        }
    }

    /// Whether there is an edit to undo (settled or not).
    #[must_use]
    pub fn can_undo(&self) -> bool {
        !self.undo.is_empty() || self.track != self.settled
    }

    /// Whether there is an undone edit to redo (an edit made since the undo drops them).
    #[must_use]
    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty() && self.track == self.settled
    }

    /// Takes the last edit back; `false` if there is none.
    pub fn undo(&mut self) -> bool {
        self.travel(true)
    }

    /// Makes the last undone edit again; `false` if there is none.
    pub fn redo(&mut self) -> bool {
        self.travel(false)
    }

    /// One step back through the history (`back`) or forward again: the track is swapped with
    /// the newest one on that side, settled, and the selection kept in range.
    fn travel(&mut self, back: bool) -> bool {
        self.settle();
        let (from, to) = if back {
            (&mut self.undo, &mut self.redo)
        } else {
            (&mut self.redo, &mut self.undo)
        };
        let Some(track) = from.pop() else {
            return false;
        };
        to.push(std::mem::replace(&mut self.track, track));
        self.settled = self.track.clone();
        let n = self.track.gates.len();
        self.selected = self.selected.filter(|_| n > 0).map(|i| i.min(n - 1));
        true
    }

    /// Whether the edit differs from the file.
    #[must_use]
    pub fn unsaved(&self) -> bool {
        self.track != self.saved
    }

    /// What is wrong with the edited track (`field: reason`), if anything: a track that would
    /// not load back is neither saved nor flown.
    #[must_use]
    pub fn problem(&self) -> Option<String> {
        self.track.problem()
    }

    /// Adds a gate after the selected one (or at the end), `NEW_GATE_SPACING_M` beyond it along
    /// its heading, and selects it.
    pub fn add_gate(&mut self) {
        let after = self
            .selected
            .filter(|&i| i < self.track.gates.len())
            .unwrap_or(self.track.gates.len().saturating_sub(1));
        let gate = match self.track.gates.get(after) {
            Some(g) => {
                let yaw = g.yaw_deg.to_radians();
                let mut next = g.clone();
                next.position[0] += NEW_GATE_SPACING_M * yaw.cos();
                next.position[1] += NEW_GATE_SPACING_M * yaw.sin();
                next
            }
            None => Gate::new(self.track.start.position, 1.5),
        };
        let at = (after + 1).min(self.track.gates.len());
        self.track.gates.insert(at, gate);
        self.selected = Some(at);
    }

    /// Deletes gate `i`. A selected gate stays selected; when it is the one deleted, the
    /// selection moves to its neighbour.
    pub fn delete_gate(&mut self, i: usize) {
        if i >= self.track.gates.len() {
            return;
        }
        self.track.gates.remove(i);
        let n = self.track.gates.len();
        self.selected = match self.selected {
            _ if n == 0 => None,
            Some(s) if s > i => Some(s - 1),
            Some(s) if s == i => Some(i.min(n - 1)),
            other => other,
        };
    }

    /// Moves gate `i` one place earlier (`earlier`) or later in the race order.
    pub fn reorder(&mut self, i: usize, earlier: bool) {
        let j = if earlier {
            i.checked_sub(1)
        } else {
            Some(i + 1)
        };
        if let Some(j) = j.filter(|&j| j < self.track.gates.len() && i < self.track.gates.len()) {
            self.track.gates.swap(i, j);
            self.selected = Some(j);
        }
    }

    /// Saves the edit to `path` atomically.
    ///
    /// # Errors
    /// The track is invalid (named field) or the file cannot be written; nothing is changed then.
    pub fn save(&mut self) -> Result<(), TrackError> {
        self.track.save(Path::new(&self.path))?;
        self.saved = self.track.clone();
        Ok(())
    }

    /// Opens `path`, dropping any unsaved edit.
    ///
    /// # Errors
    /// The file does not load (file, line and field).
    pub fn open(&mut self) -> Result<(), TrackError> {
        let track = Track::load(Path::new(&self.path))?;
        self.track = track.clone();
        self.saved = track.clone();
        self.settled = track;
        self.undo.clear();
        self.redo.clear();
        self.selected = None;
        Ok(())
    }

    /// Starts planning the edited track's reference (its laps, the full limits of `quad`) on a
    /// background thread; a replan already running is left to finish unheard. With the current
    /// reference `from`, the plan is continued from it (`plan --warm-start`: after a small edit
    /// it still passes near every gate), and planned afresh when it does not fly the edit.
    pub fn start_replan(&mut self, quad: &QuadParams, from: Option<Arc<Trajectory>>) {
        let (tx, rx) = mpsc::channel();
        let problem = PlanProblem::for_track(&self.track, self.track.laps, quad, 1.0);
        let settings = PlanSettings::default();
        std::thread::spawn(move || {
            let progress = tx.clone();
            // The window may have closed or started another replan: nobody to tell.
            let mut report = |p| drop(progress.send(ReplanMessage::Progress(p)));
            let result = plan_from_or_afresh(&problem, &settings, from.as_deref(), &mut report)
                .map(|(plan, warm)| (plan.trajectory, warm))
                .map_err(|e| e.to_string());
            let _ = tx.send(ReplanMessage::Done(result));
        });
        self.replan = Some(Replan {
            progress: rx,
            iteration: (0, settings.max_iterations),
            total_time_s: 0.0,
        });
    }

    /// Collects the replan's messages; returns its trajectory when it has just finished.
    pub fn poll_replan(&mut self) -> Option<Trajectory> {
        let replan = self.replan.as_mut()?;
        let mut done = None;
        while let Ok(message) = replan.progress.try_recv() {
            match message {
                ReplanMessage::Progress(p) => {
                    replan.iteration = (p.iteration, p.max_iterations);
                    replan.total_time_s = p.total_time_s;
                }
                ReplanMessage::Done(result) => done = Some(result),
            }
        }
        match done? {
            Ok((trajectory, warm)) => {
                self.message = Some(format!(
                    "replanned{}: {:.2} s",
                    if warm { " from the reference" } else { "" },
                    trajectory.duration_s()
                ));
                self.replan = None;
                Some(trajectory)
            }
            Err(e) => {
                self.message = Some(format!("replan failed: {e}"));
                self.replan = None;
                None
            }
        }
    }

    /// Whether a replan is running.
    #[must_use]
    pub fn replanning(&self) -> bool {
        self.replan.is_some()
    }

    /// The editor panel: gate list, the selected gate's fields, the start pose, validation,
    /// file and replan controls (a replan continues from `reference`, the one flown now).
    pub fn ui(
        &mut self,
        ui: &mut egui::Ui,
        quad: &QuadParams,
        reference: Option<&Arc<Trajectory>>,
    ) -> EditorAction {
        let mut action = EditorAction::None;
        ui.horizontal(|ui| {
            ui.label("file");
            ui.text_edit_singleline(&mut self.path);
        });
        ui.horizontal(|ui| {
            if ui.button("Save").clicked() {
                self.message = self.save().err().map(|e| e.to_string());
            }
            if ui.button("Open").clicked() {
                if self.unsaved() {
                    self.confirm_open = true;
                } else {
                    self.message = self.open().err().map(|e| e.to_string());
                }
            }
            if ui
                .add_enabled(self.can_undo(), egui::Button::new("Undo"))
                .on_hover_text("Ctrl+Z")
                .clicked()
            {
                self.undo();
            }
            if ui
                .add_enabled(self.can_redo(), egui::Button::new("Redo"))
                .on_hover_text("Ctrl+Shift+Z or Ctrl+Y")
                .clicked()
            {
                self.redo();
            }
            if self.unsaved() {
                ui.colored_label(egui::Color32::YELLOW, "unsaved changes");
            }
        });
        if self.confirm_open {
            ui.horizontal(|ui| {
                ui.colored_label(egui::Color32::YELLOW, "Discard the unsaved changes?");
                if ui.button("Discard and open").clicked() {
                    self.confirm_open = false;
                    self.message = self.open().err().map(|e| e.to_string());
                }
                if ui.button("Keep editing").clicked() {
                    self.confirm_open = false;
                }
            });
        }
        ui.horizontal(|ui| {
            ui.label("laps");
            ui.add(egui::DragValue::new(&mut self.track.laps).range(1..=20));
            ui.label("start");
            xyz(ui, &mut self.track.start.position);
            ui.add(
                egui::DragValue::new(&mut self.track.start.yaw_deg)
                    .speed(1.0)
                    .suffix("°"),
            );
        });
        self.gate_list(ui);
        if let Some(i) = self.selected.filter(|&i| i < self.track.gates.len()) {
            gate_fields(ui, i, &mut self.track.gates[i]);
        }
        match self.problem() {
            Some(problem) => {
                ui.colored_label(egui::Color32::LIGHT_RED, format!("invalid: {problem}"));
            }
            None => {
                ui.horizontal(|ui| {
                    if ui.button("Fly this track").clicked() {
                        action = EditorAction::Fly;
                    }
                    let replan = ui.add_enabled(!self.replanning(), egui::Button::new("Replan"));
                    if replan.clicked() {
                        self.start_replan(quad, reference.cloned());
                    }
                });
            }
        }
        if let Some(r) = &self.replan {
            let (i, max) = r.iteration;
            ui.add(
                egui::ProgressBar::new(i as f32 / max.max(1) as f32)
                    .text(format!("SQP {i}/{max} · {:.2} s", r.total_time_s)),
            );
            ui.ctx().request_repaint();
        }
        if let Some(trajectory) = self.poll_replan() {
            action = EditorAction::Reference(Box::new(trajectory));
        }
        if let Some(message) = &self.message {
            ui.label(message.as_str());
        }
        action
    }

    fn gate_list(&mut self, ui: &mut egui::Ui) {
        let mut op = None;
        egui::ScrollArea::vertical()
            .max_height(160.0)
            .show(ui, |ui| {
                for (i, g) in self.track.gates.iter().enumerate() {
                    ui.horizontal(|ui| {
                        let label = format!(
                            "gate {i}: ({:.1}, {:.1}, {:.1}) {:.0}°",
                            g.position[0], g.position[1], g.position[2], g.yaw_deg
                        );
                        if ui
                            .selectable_label(self.selected == Some(i), label)
                            .clicked()
                        {
                            self.selected = Some(i);
                        }
                        if ui.small_button("up").clicked() {
                            op = Some((i, Some(true)));
                        }
                        if ui.small_button("down").clicked() {
                            op = Some((i, Some(false)));
                        }
                        if ui.small_button("delete").clicked() {
                            op = Some((i, None));
                        }
                    });
                }
            });
        match op {
            Some((i, Some(earlier))) => self.reorder(i, earlier),
            Some((i, None)) => self.delete_gate(i),
            None => {}
        }
        if ui.button("Add gate").clicked() {
            self.add_gate();
        }
        ui.weak(
            "In the viewport: click a gate to select it, drag it to move it, Ctrl-drag to lift it, Alt-drag to turn it.",
        );
    }
}

/// Three drag values for a position, m.
fn xyz(ui: &mut egui::Ui, p: &mut [f64; 3]) {
    for v in p.iter_mut() {
        ui.add(egui::DragValue::new(v).speed(0.05).suffix(" m"));
    }
}

/// The fields of gate `i`: position, rotation, opening.
fn gate_fields(ui: &mut egui::Ui, i: usize, g: &mut Gate) {
    ui.label(format!("gate {i}"));
    ui.horizontal(|ui| {
        ui.label("position");
        xyz(ui, &mut g.position);
    });
    ui.horizontal(|ui| {
        ui.label("yaw / pitch / roll");
        for a in [&mut g.yaw_deg, &mut g.pitch_deg, &mut g.roll_deg] {
            ui.add(egui::DragValue::new(a).speed(1.0).suffix("°"));
        }
    });
    ui.horizontal(|ui| {
        ui.label("opening");
        for s in &mut g.size {
            ui.add(egui::DragValue::new(s).speed(0.02).suffix(" m"));
        }
    });
}

/// Where a track opened by name is saved by default: `tracks/<name>.ron`.
#[must_use]
pub fn default_path(track: &Track) -> PathBuf {
    PathBuf::from(format!("tracks/{}.ron", track.name))
}

#[cfg(test)]
mod tests;
