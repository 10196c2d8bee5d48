"""The fleet on loopback, watched in a real browser: ``uvd router`` (mutual TLS, access
control), two dry-run robots and a light publisher (``uvd fleet-sim``) as clients, ``uvd
dashboard``, and Debian's headless Chromium driven by selenium.

The screenshot is saved to ``.cache/fleet-dashboard.png`` (README shows a copy)."""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path

import pytest

from app.config import project_home
from tests.fleet.conftest import (
    TOKEN,
    Procs,
    chromium,
    dashboard_yaml,
    free_port,
    http,
    make_certs,
    need_browser,
    robot_yaml,
    robots_api,
)

SHOT = project_home() / ".cache" / "fleet-dashboard.png"
ACTIVE = {"CONNECT", "HOME", "CAPTURE", "PERCEIVE", "SELECT", "PLAN", "EXECUTE", "VERIFY"}
A, B, S = ("ward3", "uvd-01"), ("ward5", "uvd-02"), ("ward7", "sim-0000")


def cell(driver, who: tuple[str, str], css: str) -> str:
    from selenium.common.exceptions import NoSuchElementException, StaleElementReferenceException

    for _ in range(20):  # a row is redrawn on every sample: read it again if it went stale
        try:
            return str(driver.find_element("css selector", f"#r-{who[0]}-{who[1]} {css}").text)
        except StaleElementReferenceException:
            continue
        except NoSuchElementException:
            return ""
    return ""


def click(driver, css: str) -> None:
    from selenium.common.exceptions import StaleElementReferenceException

    for _ in range(50):
        try:
            driver.find_element("css selector", css).click()
            return
        except StaleElementReferenceException:
            time.sleep(0.01)
    raise AssertionError(f"{css}: could not be clicked")


def until(what: str, fn, timeout: float, step: float = 0.05):
    end = time.time() + timeout
    while time.time() < end:
        v = fn()
        if v:
            return v
        time.sleep(step)
    raise AssertionError(f"not within {timeout} s: {what}")


@pytest.mark.slow
@pytest.mark.timing
def test_fleet_dashboard_in_chromium(tmp_path: Path, procs: Procs) -> None:
    need_browser()
    ep = f"tls/127.0.0.1:{free_port()}"
    certs = make_certs(tmp_path / "certs", ",".join(f"{s}/{r}" for s, r in (A, B, S)), ep)
    procs.start("router", "router", "--config", str(certs / "router.json5"))
    procs.wait_log("router", "access control on")
    web = free_port()
    base = f"http://127.0.0.1:{web}"
    dash = dashboard_yaml(tmp_path, ep, certs)
    procs.start("dashboard", "dashboard", "--listen", f"127.0.0.1:{web}", "--config", str(dash))
    until("the dashboard answers", lambda: _answers(base), 30)
    cfg_a = robot_yaml(tmp_path, *A, ep, certs, "127.0.0.41")
    cfg_b = robot_yaml(tmp_path, *B, ep, certs, "127.0.0.42")
    procs.start("a", "run", "--config", str(cfg_a), "--dry-run")
    procs.start("b", "run", "--config", str(cfg_b), "--dry-run")
    sim = procs.start(
        "sim",
        "fleet-sim",
        "1",
        "--site",
        S[0],
        "--connect",
        ep,
        "--zenoh-config",
        str(certs / f"robot.{S[0]}.{S[1]}.json5"),
    )
    driver = chromium(tmp_path / "profile")
    try:
        driver.get(base)
        for who in (A, B, S):
            until(
                f"{who} on the page",
                lambda who=who: cell(driver, who, ".state") not in ("", "-"),
                120,
            )

        # killing a publisher: offline within 2 s (its liveliness token goes with it)
        os.kill(sim.pid, signal.SIGKILL)
        t_kill = time.time()
        until("the killed one offline", lambda: cell(driver, S, "td:nth-child(3)") == "OFFLINE", 2)
        offline_s = time.time() - t_kill

        # abort of B from the page: a wrong token first (401, shown), then the right one
        # (as soon as it is under way: the abort button shows for the active states)
        until("B under way", lambda: cell(driver, B, ".state") in ACTIVE - {"CONNECT"}, 240, 0.1)
        # the operator's button stays the same element while the row updates (a row rebuilt
        # on every sample replaced it under the pointer: CI lost a click that way)
        button = driver.find_element("css selector", f"#r-{B[0]}-{B[1]} button.abort")
        time.sleep(1.5)  # B publishes at 1 Hz at least (status.idle_rate_hz), 20 Hz moving
        assert button.is_displayed()  # not stale: the same element, still shown
        driver.find_element("id", "token").send_keys("wrong-token-wrong-token")
        button.click()
        until(
            "the refusal shown",
            lambda: "refused (401)" in driver.find_element("id", "msg").text,
            10,
        )
        driver.find_element("id", "token").clear()
        driver.find_element("id", "token").send_keys(TOKEN)
        t_abort = time.time()
        click(driver, f"#r-{B[0]}-{B[1]} button.abort")
        until(
            "abort accepted", lambda: "accepted=true" in driver.find_element("id", "msg").text, 10
        )
        until("B ABORTED on the page", lambda: cell(driver, B, ".state") == "ABORTED", 20)
        abort_s = time.time() - t_abort
        assert not button.is_displayed(), "an ABORTED robot's row still offers abort"
        rc_b = dict(procs.procs)["b"].wait(120)
        assert rc_b == 4, procs.log("b")
        (run_b,) = [p for p in (tmp_path / f"runs-{B[1]}").iterdir() if p.is_dir()]
        meta = json.loads((run_b / "run.json").read_text())
        assert meta["outcome"] == "ABORTED" and "remotely" in json.dumps(meta), meta
        sim_rec = json.loads((run_b / "simulator.json").read_text())
        lamp = 0  # robot.lamp_output default (config/default.yaml)
        assert not (int(sim_rec["dout"]) >> lamp) & 1, "the lamp output is high after abort"

        # robot A's progress rises during EXECUTE, then a fault injected into its simulator
        until("A executing", lambda: cell(driver, A, ".state") == "EXECUTE", 240, 0.1)
        seen = [int(cell(driver, A, ".pct").rstrip("%") or 0)]
        until(
            "A's progress rising",
            lambda: seen.append(int(cell(driver, A, ".pct").rstrip("%") or 0))
            or seen[-1] > seen[0],
            60,
        )
        fault_port = _yaml(cfg_a)["sim"]["fault_port"]
        with socket.create_connection(("127.0.0.41", fault_port), timeout=5) as s:
            s.sendall(b"protective_stop\n")
            t_fault = time.time()
            assert s.recv(100).startswith(b"ok")
        until("A's fault on the page", lambda: cell(driver, A, ".faults") not in ("", "-"), 1.0)
        fault_s = time.time() - t_fault

        # history from the robot, and its report fetched through Zenoh
        click(driver, f"#r-{B[0]}-{B[1]} button.history")
        until("B's history", lambda: run_b.name in driver.find_element("id", "history").text, 15)
        link = driver.find_element("css selector", "#jobs a.report")
        href = link.get_attribute("href")
        link.click()
        until("the report tab", lambda: len(driver.window_handles) == 2, 10)
        driver.switch_to.window(driver.window_handles[1])
        until("the report page", lambda: run_b.name in driver.page_source, 20)
        driver.switch_to.window(driver.window_handles[0])
        code, body = http(str(href))
        assert code == 200 and run_b.name.encode() in body

        # the log shows the refusal, the fault and the abort; the API agrees with the page
        log = driver.find_element("id", "log").text
        assert "abort refused: wrong or missing token" in log and "protective" in log, log
        api = robots_api(base)
        assert api[f"{B[0]}/{B[1]}"]["state"] == "ABORTED"
        assert api[f"{S[0]}/{S[1]}"]["online"] is False
        SHOT.parent.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(SHOT))
        print(
            f"offline after kill {offline_s:.2f} s, fault shown after {fault_s:.2f} s, "
            f"ABORTED shown {abort_s:.2f} s after the click; screenshot {SHOT}"
        )
        assert "wrong or missing token" in procs.log("dashboard")  # logged
    finally:
        driver.quit()


def _answers(base: str) -> bool:
    try:
        return http(f"{base}/api/robots", timeout=2)[0] == 200
    except OSError:
        return False


def _yaml(p: Path) -> dict:
    import yaml

    return yaml.safe_load(p.read_text())
