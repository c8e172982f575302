"""The web page in headless chromium against a real server: it connects, says a sentence, and
draws changing frames whose matte is transparent; the page reports no error.

With ``AVATAR_UPDATE_DOCS=1`` it runs on the default avatar instead of the tiny test bundle and
the mid-sentence screenshot replaces docs/web/page.png.
"""

from __future__ import annotations

import asyncio
import base64
import os
import re
import shutil
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.browser.cdp import Browser
from tests.server.conftest import live_server

ROOT = Path(__file__).resolve().parents[2]
SENTENCE = "Hello, I am your assistant. How can I help you today?"


async def say_and_sample(browser: Browser) -> list[dict]:
    """The page says ``SENTENCE``; six samples of what it shows (``avatarApp.sample()``)
    0.15 s apart once it speaks."""
    await browser.js(f"avatarApp.say({SENTENCE!r})")
    await browser.wait_for("avatarApp.speaking !== null")
    samples = []
    for _ in range(6):
        samples.append(await browser.js("avatarApp.sample()"))
        await asyncio.sleep(0.15)
    return samples
@pytest.mark.browser
@pytest.mark.slow
@pytest.mark.parametrize(("query", "fmt"), [("", "webm-vp8"), ("?format=rgba", "rgba"),
                                           ("?format=mp4-h264-packed", "mp4-h264-packed")])
def test_the_page_streams_the_avatar_with_its_matte(bundles, tmp_path, query, fmt):
    docs = os.environ.get("AVATAR_UPDATE_DOCS") == "1" and fmt == "webm-vp8"
    with live_server(ROOT / "avatars" if docs else bundles, max_sessions=2) as server:
        async def go() -> bytes:
            async with Browser() as browser:
                await browser.call("Page.navigate", url=server.url + "/" + query)
                await browser.wait_for("window.avatarApp && avatarApp.framesDrawn > 5")
                await browser.wait_for("avatarApp.sample() !== null")  # the video has a frame
                shown = await browser.js("document.getElementById('format').textContent")
                assert shown.startswith(fmt + " (")  # the page says which format it uses
                await browser.js("""(() => { const b = document.getElementById('background');
                    b.value = '#2b4a6f'; b.dispatchEvent(new Event('input')); })()""")
                await browser.wait_for("document.getElementById('map-img').naturalWidth > 0")
                style = await browser.js("""(() => {
                    const img = document.getElementById('map-img'), r = img.getBoundingClientRect();
                    img.dispatchEvent(new MouseEvent('click', {bubbles: true,
                        clientX: r.left + r.width * 0.75, clientY: r.top + r.height * 0.3}));
                    return document.getElementById('style-name').textContent; })()""")
                assert re.fullmatch(r"\(-?\d+\.\d\d, -?\d+\.\d\d\) × 1\.00", style)  # a point
                sent = await browser.js("""(() => { const s = document.getElementById('intensity');
                    s.value = '0.5'; s.dispatchEvent(new Event('input'));
                    return [avatarApp.lastStyle,
                            document.getElementById('style-name').textContent]; })()""")
                assert sent[0]["intensity"] == 0.5 and len(sent[0]["point"]) == 2
                assert sent[1].endswith("× 0.50")  # the slider rescales the chosen style
                samples = await say_and_sample(browser)
                shot = await browser.call("Page.captureScreenshot", format="png")
                rect = await browser.js("""(() => { const r = document.getElementById('backdrop')
                    .getBoundingClientRect(); return [r.left, r.top, r.width, r.height]; })()""")
                await browser.wait_for("avatarApp.speaking === null", timeout_s=30)
                assert len({s["sum"] for s in samples}) >= 4  # the face moves
                # the matte reaches the canvas (the tiny bundle's is ~9/255 at the corner)
                assert all(s["corner"] < 32 and s["centre"] > 200 for s in samples)
                assert await browser.js("avatarApp.ttffMs") > 0
                assert await browser.js("avatarApp.errors") == []
                assert browser.page_errors() == []
                return base64.b64decode(shot["data"]), rect

        png, rect = asyncio.run(go())
        assert server.logs.tracebacks() == []
    assert png[:4] == b"\x89PNG"
    (tmp_path / "page.png").write_bytes(png)
    from PIL import Image

    shot = np.asarray(Image.open(tmp_path / "page.png").convert("RGB")).astype(int)
    left, top, width, height = (round(v) for v in rect)
    # where the matte is (nearly) 0 the page background shows through the avatar's frame
    assert np.abs(shot[top + 12, left + 12] - [0x2B, 0x4A, 0x6F]).max() <= 12
    assert np.abs(shot[top + height // 2, left + width // 2] - [0x2B, 0x4A, 0x6F]).max() > 40
    if docs:
        target = ROOT / "docs" / "web" / "page.png"
        target.parent.mkdir(exist_ok=True)
        shutil.copy(tmp_path / "page.png", target)


@pytest.mark.browser
@pytest.mark.slow
def test_the_page_speaks_a_dropped_file_and_the_microphone(bundles, speech):
    """A WAV dropped on the avatar is uploaded, spoken back with the mouth in sync; the
    microphone (Chromium's fake device: a beep) opens a live-audio utterance that ends."""
    from tests.speech.conftest import encode

    wav = base64.b64encode(encode(speech.pcm, speech.sample_rate_hz, "wav")).decode()
    fake_mic = ("--use-fake-device-for-media-stream", "--use-fake-ui-for-media-stream")
    with live_server(bundles, max_sessions=2) as server:
        async def go() -> None:
            async with Browser(flags=fake_mic) as browser:
                await browser.call("Page.navigate", url=server.url + "/?format=rgba")
                await browser.wait_for("window.avatarApp && avatarApp.framesDrawn > 5")
                await browser.js(f"""(() => {{
                    const bytes = Uint8Array.from(atob({wav!r}), (c) => c.charCodeAt(0));
                    const dt = new DataTransfer();
                    dt.items.add(new File([bytes], "take.wav", {{ type: "audio/wav" }}));
                    document.getElementById('backdrop').dispatchEvent(
                        new DragEvent('drop', {{ dataTransfer: dt, bubbles: true,
                                                 cancelable: true }}));
                }})()""")
                await browser.wait_for("avatarApp.lastAlignment !== null")
                await browser.wait_for("avatarApp.speaking !== null")
                uid = await browser.js("avatarApp.speaking")
                await browser.wait_for("avatarApp.speaking === null", timeout_s=30)
                chunks = await browser.js(f"avatarApp.audioChunks.get({uid!r}) || 0")
                frames = round(speech.duration_s * 25) + 10  # lead + speech + trail
                assert abs(chunks - frames) <= 1  # the user's audio, a chunk per frame
                assert await browser.js("avatarApp.ttffMs") > 0
                await browser.js("document.getElementById('mic').click()")
                await browser.wait_for("avatarApp.liveUid !== null")
                live = await browser.js("avatarApp.liveUid")
                await browser.wait_for(f"(avatarApp.audioChunks.get({live!r}) || 0) > 10")
                await browser.js("document.getElementById('mic').click()")
                await browser.wait_for("avatarApp.mic === null && avatarApp.speaking === null",
                                       timeout_s=30)
                assert await browser.js("avatarApp.errors") == []
                assert browser.page_errors() == []

        asyncio.run(go())
        assert server.logs.tracebacks() == []


@pytest.mark.browser
@pytest.mark.slow
def test_the_page_lets_the_user_pick_the_avatar(tiny_bundle, tmp_path):
    """Two avatars side by side: the picker lists both, ``?avatar=`` opens one, and picking
    the other opens a new session on it that streams."""
    root = tmp_path / "bundles"
    for name in ("tiny", "second"):
        shutil.copytree(tiny_bundle, root / name)
    with live_server(root, max_sessions=2) as server:
        async def go() -> None:
            async with Browser() as browser:
                await browser.call("Page.navigate", url=server.url + "/?format=rgba&avatar=second")
                await browser.wait_for("window.avatarApp && avatarApp.framesDrawn > 5")
                assert await browser.js("avatarApp.session.avatar || avatarApp.avatar.id") \
                    == "second"
                options = await browser.js("[...document.getElementById('avatar-pick')"
                                           ".options].map((o) => o.value)")
                assert sorted(options) == ["second", "tiny"]
                first = await browser.js("avatarApp.session.session_id")
                await browser.js("""(() => { const s = document.getElementById('avatar-pick');
                    s.value = 'tiny'; s.dispatchEvent(new Event('change')); })()""")
                await browser.wait_for(f"avatarApp.session.session_id !== {first!r} && "
                                       "avatarApp.avatar.id === 'tiny'")
                drawn = await browser.js("avatarApp.framesDrawn")
                await browser.wait_for(f"avatarApp.framesDrawn > {drawn} + 5")
                assert (await browser.js("document.getElementById('state').textContent")
                        ).startswith("streaming")
                # a style named from an example shows as a button after a refresh, and speaks
                assert await browser.js("document.getElementById('named').hidden") is False
                ref = np.random.default_rng(0).normal(0, 1, (80, 518)).round(3).tolist()
                async with httpx.AsyncClient(base_url=server.url) as http:
                    made = await http.post("/v1/avatars/tiny/styles",
                                           json={"name": "calm", "params": ref})
                assert made.status_code == 201, made.text
                await browser.js("document.getElementById('named-refresh').click()")
                await browser.wait_for("document.querySelectorAll('#named-styles button')"
                                       ".length === 1")
                sent = await browser.js("""(() => {
                    document.querySelector('#named-styles button').click();
                    return [avatarApp.lastStyle,
                            document.getElementById('style-name').textContent]; })()""")
                assert sent == [{"preset": "calm", "intensity": 1}, "calm × 1.00"]
                assert await browser.js("avatarApp.errors") == []
                assert browser.page_errors() == []

        asyncio.run(go())
        assert server.logs.tracebacks() == []


@pytest.mark.browser
@pytest.mark.slow
def test_the_page_plays_over_webrtc(bundles):
    """``?transport=webrtc``: chromium's RTCPeerConnection posts its offer to the WHEP URL; the
    packed VP8 is unpacked in the shader with the matte right, Opus audio flows, the data channel
    carries say and the events, and leaving frees the session."""
    # host candidates as addresses: the server resolves no mDNS names (docs/protocol.md)
    flags = ("--disable-features=WebRtcHideLocalIpsWithMdns",)
    # a page that navigates away may leave without a DTLS close: consent checks 0.3 s apart
    with live_server(bundles, max_sessions=2, webrtc_consent_interval_s=0.3) as server:
        async def go() -> None:
            async with Browser(flags=flags) as browser:
                await browser.call("Page.navigate", url=server.url + "/?transport=webrtc")
                await browser.wait_for("window.avatarApp && avatarApp.framesDrawn > 5",
                                       timeout_s=60)
                await browser.wait_for("avatarApp.sample() !== null")
                assert (await browser.js("document.getElementById('format').textContent")
                        ).startswith("webrtc (")
                assert (await browser.js("document.getElementById('state').textContent")
                        ).startswith("streaming")
                before = await browser.js("avatarApp.rtcStats()")
                samples = await say_and_sample(browser)
                await browser.wait_for("avatarApp.speaking === null", timeout_s=30)
                after = await browser.js("avatarApp.rtcStats()")
                assert len({s["sum"] for s in samples}) >= 4  # the face moves
                assert all(s["corner"] < 32 and s["centre"] > 200 for s in samples)  # the matte
                assert after["framesDecoded"] > before["framesDecoded"] + 25
                assert after["audioPackets"] > before["audioPackets"] + 50  # 20 ms packets
                assert after["audioEnergy"] > before["audioEnergy"]  # speech, not only silence
                assert await browser.js("avatarApp.ttffMs") > 0
                assert await browser.js("avatarApp.errors") == []
                assert browser.page_errors() == []
                assert len(server.state.manager.sessions) == 1
                await browser.call("Page.navigate", url="about:blank")  # the peer goes away
                deadline = asyncio.get_running_loop().time() + 6 * (1.2 * 0.3 + 0.5) + 3
                while server.state.manager.sessions:
                    assert asyncio.get_running_loop().time() < deadline, "not freed"
                    await asyncio.sleep(0.1)

        asyncio.run(go())
        assert server.logs.tracebacks() == []
