import time
from tests.webui.conftest import OPERATOR, api_client, new_tablet_page, sign_in_as, network_switch

def test_dbg(browser, live_server):
    with api_client(live_server, OPERATOR) as api:
        pid = api.post("/api/participants", json={"code": "PS-DBG", "body_mass_kg": 70.0, "height_m": 1.7, "paretic_side": "right", "gain_fraction": 0.2, "max_torque_nm": 40.0}).json()["id"]
        sid = api.post("/api/sessions", json={"participant_id": pid, "source": "simulated"}).json()["id"]
        api.post(f"/api/sessions/{sid}/start").raise_for_status()
    cm = network_switch(live_server)
    net = cm.__enter__()
    context, page, watch = new_tablet_page(browser, net.base_url)
    sent, recv = [], []
    def on_ws(ws):
        if "/live" in ws.url:
            ws.on("framesent", lambda f: sent.append(time.monotonic()) if "heartbeat" in str(f) else None)
            ws.on("framereceived", lambda f: recv.append(time.monotonic()))
    page.on("websocket", on_ws)
    sign_in_as(page, OPERATOR)
    page.goto(f"/#/live/{sid}")
    page.wait_for_selector("#charts:not(.is-stale)", timeout=30_000)
    page.tap("#arm"); page.wait_for_selector("#confirm[open]"); page.tap("#confirm-ok")
    page.wait_for_selector("#loop-state[data-state='armed']", timeout=15000)
    t_open = time.monotonic()
    page.tap("#leg-toggle")
    page.wait_for_selector("#leg-iframe")
    for i in range(10):
        page.wait_for_timeout(1000)
    def gaps(ts):
        g = [(round(b - a, 2), round(a - t_open, 1)) for a, b in zip(ts, ts[1:])]
        return sorted(g, reverse=True)[:4]
    print("\nSENT gaps", gaps(sent), "RECV gaps", gaps(recv))
    with api_client(live_server, OPERATOR) as api:
        ev = [ (e["at"], e["message"]) for e in api.get(f"/api/sessions/{sid}/events").json() if "dashboard_lost" in str(e)]
    print("LOST", ev, "t_open", time.time() - (time.monotonic() - t_open))
    context.close()
