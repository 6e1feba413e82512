// What the operator confirms before the live view's actuation commands (arm or re-arm, resume,
// stop), and the commands themselves. Pause only lowers the torque, like the e-stop: no dialog.
import { get, post } from "../api.js";
import { h, fmt } from "../dom.js";
import { confirmAction } from "../dialog.js";
import { commandScale, toPercent } from "../assistance.js";
import { LoopState } from "../vocabulary.js";

/** ARM, or RE-ARM from a latched fault, after the gain it will use is confirmed. */
export async function armOrRearm(state, act) {
  const { participant, session, sessionId } = state;
  const rearm = state.loopState === LoopState.FAULTED;
  // The gain about to be used is the target: the applied gain is 0 while disarmed and ramps up.
  const targetFraction = state.latest?.gain.target ?? session.gain_fraction ?? participant.gain_fraction;
  const massKg = participant.body_mass_kg;
  const ok = await confirmAction({
    title: rearm ? "Re-arm assistance?" : "Arm assistance?",
    body: [
      rearm ? "This clears the latched fault and lets the exo apply torque again." : "The exo will start applying assistance torque.",
      h(
        "p",
        { id: "confirm-gain" },
        `Gain target ${fmt(toPercent(targetFraction), 1)} % of body mass × ${fmt(massKg, 1)} kg = ${fmt(commandScale(targetFraction, massKg), 1)} Nm per Nm/kg; `
          + `applied now 0 %, ramping in to the target over a few seconds; cap ${fmt(participant.max_torque_nm, 0)} Nm.`,
      ),
      "Make sure the participant is ready and walking.",
    ],
    confirmLabel: rearm ? "RE-ARM" : "ARM",
  });
  if (ok) await act(rearm ? "Re-arm" : "Arm", () => post(`/api/sessions/${sessionId}/rearm`));
}

/** Stop the session (confirmed); the state takes the stopped session from the answer. */
export async function stopSession(state, act) {
  const { sessionId } = state;
  const ok = await confirmAction({ title: "Stop the session?", body: ["Assistance goes to zero and recording ends."], confirmLabel: "Stop session", danger: true });
  if (!ok) return;
  await act("Stop", async () => {
    const ack = await post(`/api/sessions/${sessionId}/stop`);
    state.session = ack?.session ?? (await get(`/api/sessions/${sessionId}`));
    return ack;
  });
}

/** Pause at once, or Resume (confirmed) when `resume`. */
export async function pauseOrResume(state, act, resume) {
  const { sessionId } = state;
  if (!resume) {
    await act("Pause", () => post(`/api/sessions/${sessionId}/pause`));
    return;
  }
  const target = state.latest?.gain.target ?? state.session.gain_fraction;
  const ok = await confirmAction({
    title: "Resume assistance?",
    body: [
      h("p", { id: "confirm-gain" }, `The exo is armed again and the gain ramps from 0 back to its target of ${fmt(toPercent(target), 0)} % of body mass over a few seconds.`),
      "Make sure the participant is ready and walking.",
    ],
    confirmLabel: "Resume",
  });
  if (ok) await act("Resume", () => post(`/api/sessions/${sessionId}/resume`));
}
