// The model the dashboard shows. Every panel reads it; models.js alone writes it.

export const selection = {
  /** GET /api/models, as last polled. */
  models: [],
  /** GET /api/sweeps, as last polled, and the key of what it showed (sweeps.js). */
  sweeps: [],
  sweepKey: "",
  /** The selected model's id. */
  id: null,
  /** GET /api/models/{id}: summary, spaces, config, env_metadata. */
  detail: null,
  /** The server's env_metadata of the selected model: dimension names, units, presets, angle. */
  env: null,
  /** architecture.image_encoder of an image-observation model (CarRacing frames), else null. */
  image: null,
  /** Bumped on each model switch, so late answers for the previous model are dropped. */
  gen: 0,
};

/** Whether an answer started under generation `gen` is still for the model shown. */
export const isCurrent = (gen) => gen === selection.gen;
/** Eq. 9's linear prediction layer (Shared-PW-Net) rather than ProtoSAC's mixture. */
export const isLinear = () => !!selection.detail && selection.detail.head === "linear";
