// The dashboard's entry point (web/index.html loads it as a module): wires the panels together
// and polls the model list. No build step; the server compiles these files into its binary.

import { auth, initToken } from "./api.js";
import { initStatus } from "./status.js";
import { initTokenForm } from "./token.js";
import { initModels, loadModels } from "./models.js";
import { onExplained } from "./explorer.js";
import { renderDecision } from "./decision.js";
import { initGallery, markActive } from "./gallery.js";
import { initPruning } from "./pruning.js";
import { initFidelity } from "./fidelity.js";
import { initEpisode } from "./episode.js";

initToken();
initStatus();
initTokenForm(() => loadModels(true));
initModels();
initGallery();
initPruning();
initFidelity();
initEpisode();
onExplained((e, state) => { renderDecision(e, state); markActive(e.most_active); });

loadModels(true);
// Pick up new and reloaded checkpoints (a run that is still training shows up live).
setInterval(() => { if (!document.hidden && !auth.blocked) loadModels(false); }, 3000);
