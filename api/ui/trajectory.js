// The trajectory view (on the planner's API): targets, obstacles, the planned path, the run.
// Until the service has POST /api/v1/trajectories/plan, the view says so.

export class TrajectoryView {
  constructor(root, { api, rig, canRun, isOperator }) {
    this.root = root;
    this.api = api;
    this.rig = rig;
    this.canRun = canRun;
    this.isOperator = isOperator;
    this.available = null;
  }

  async shown() {
    if (this.available !== null) return;
    try {
      const schema = await this.api.get("/openapi.json");
      this.available = Boolean(schema.paths["/api/v1/trajectories/plan"]);
    } catch {
      this.available = false;
    }
    if (!this.available) {
      this.root.innerHTML = '<p class="muted">This service has no trajectory planner (POST /api/v1/trajectories/plan).</p>';
    }
  }

  refresh() {}

  progress() {}
}
