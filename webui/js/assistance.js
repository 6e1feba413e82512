// The torque command the loop would give, for previews: command_nm = gain × mass × estimate,
// clamped to the participant's torque cap (docs/dashboard.md). Gain is shown and entered in % of
// body mass; the API carries it as a fraction.
import { h, fmt } from "./dom.js";
import { chooseAction } from "./dialog.js";

/** A typical post-stroke paretic plantarflexion peak, for the preview (Nm/kg). */
export const TYPICAL_PF_PEAK_NM_PER_KG = 1.2;

/** Limits the API enforces (server/settings.py Limits); the server remains authoritative. */
export const GAIN_PERCENT_MAX = 40;
export const GAIN_PERCENT_STEP = 1;

/** Nm of command per Nm/kg of estimated moment. */
export function commandScale(gainFraction, bodyMassKg) {
  return gainFraction * bodyMassKg;
}

/** Peak command at a given moment, and whether the cap clamps it. */
export function peakCommand(gainFraction, bodyMassKg, maxTorqueNm, momentNmPerKg = TYPICAL_PF_PEAK_NM_PER_KG) {
  const unclamped = commandScale(gainFraction, bodyMassKg) * momentNmPerKg;
  const clamped = Number.isFinite(maxTorqueNm) && maxTorqueNm > 0 && unclamped > maxTorqueNm;
  return { unclampedNm: unclamped, commandNm: clamped ? maxTorqueNm : unclamped, clamped };
}

/** Gain as shown to clinicians: % of body mass, from the API's fraction. */
export const toPercent = (fraction) => Math.round(fraction * 1000) / 10;
export const toFraction = (percent) => Math.round(percent * 10) / 1000;

/** "target 20 % · applied 12 %": every gain shown says both (the applied gain ramps to the target). */
export function gainTargetApplied(targetFraction, appliedFraction) {
  return `target ${fmt(toPercent(targetFraction), 0)} % · applied ${fmt(toPercent(appliedFraction), 0)} %`;
}

/** A typed gain that looks like the paper's fraction (0.20) rather than a percentage (20). */
export const looksLikeFraction = (percent) => Number.isFinite(percent) && percent > 0 && percent <= 1;

/**
 * The percentage to use for a typed gain: a value that looks like a fraction asks "Did you mean
 * 20 %?" first. Resolves with the percent, or null when the question was dismissed (stay and edit).
 */
export async function confirmGainPercent(percent, bodyMassKg) {
  if (!looksLikeFraction(percent)) return percent;
  const meant = Math.round(percent * 1000) / 10;
  const scale = (p) => (Number.isFinite(bodyMassKg) ? ` (${fmt(commandScale(toFraction(p), bodyMassKg), 1)} Nm per Nm/kg)` : "");
  const choice = await chooseAction({
    title: `Did you mean ${meant} %?`,
    body: [
      h("p", { id: "gain-fraction-question" }, `You typed ${percent}. Gain is entered in % of body mass, so ${percent} means ${percent} %${scale(percent)}, almost no assistance.`),
      `${meant} % of body mass${scale(meant)} is what a gain fraction of ${percent} means in the literature.`,
    ],
    confirmLabel: `Use ${meant} %`,
    cancelLabel: `Keep ${percent} %`,
  });
  if (choice === "ok") return meant;
  return choice === "cancel" ? percent : null;
}
