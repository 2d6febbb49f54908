"""What a newcomer met on a fresh clone (issue 19): files written over silently, secrets one
`git add -A` from a commit, a replay that fell behind exiting 0, the Omega.3 without its SDK,
`None` and `nan` for what was not measured, a certificate's hosts listed twice."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QT = [sys.executable, "-m", "quadteleop"]
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def _qt(*argv: object, timeout: float = 300, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*QT, *map(str, argv)], capture_output=True, text=True, timeout=timeout, env=ENV, cwd=cwd
    )


def test_every_folder_and_file_the_readme_creates_is_ignored_by_git() -> None:
    """The README's commands write credentials, a CA and its key, recordings and outputs into
    folders of the checkout: none of them may be one `git add -A` from a commit."""
    readme = (ROOT / "README.md").read_text()
    made = set()
    for pattern in (
        r"quadteleop credentials ([\w./-]+)",
        r"quadteleop certs ([\w./-]+)",
        r"--(?:out|record|record-mcap|recordings) ([\w./-]+)",
        r"quadteleop record ([\w./-]+)",
    ):
        # (DIR, FILE, NAME.toml and friends are placeholders, not paths)
        made.update(m for m in re.findall(pattern, readme) if not m.split(".")[0].isupper())
    assert {"secrets/", "tls", "out/op.csv", "flight.mcap", "profiles/lab-wifi.toml"} <= made
    # Folders (and what goes in them) and session recordings; a profile written beside the
    # README (link.toml) is the user's to keep or commit. A folder is checked by a file in
    # it: git tells a folder only once it exists.
    made = {m for m in made if "/" in m or not Path(m).suffix or m.endswith(".mcap")}
    made = {m if Path(m).suffix else f"{m.rstrip('/')}/a.csv" for m in made}
    made |= {"recordings/session-20260101-000000.csv", "tls/ca-key.pem", "secrets/credentials"}
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        raise AssertionError("this test needs git and the checkout's .git")
    out = subprocess.run(
        ["git", "check-ignore", "--no-index", "--verbose", "--non-matching", *sorted(made)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=30,
    )
    not_ignored = [line.split("\t")[1] for line in out.stdout.splitlines() if line.startswith("::")]
    assert not not_ignored, f"git would commit {not_ignored} (README: {sorted(made)})"


def test_certs_names_each_host_once_in_what_it_prints_and_writes(tmp_path: Path) -> None:
    from cryptography import x509

    out = _qt("certs", tmp_path / "tls", "--host", "127.0.0.1", "--host", "HOST-B",
              "--host", "[::1]", "--host", "host-b", timeout=60)  # fmt: skip
    assert out.returncode == 0, out.stderr
    listed = re.search(r"certificates \((.*)\) to ", out.stdout)
    assert listed is not None, out.stdout
    hosts = listed.group(1).split(", ")
    assert hosts == ["127.0.0.1", "host-b", "::1", "localhost"]
    for role in ("master", "slave", "monitor"):
        cert = x509.load_pem_x509_certificate((tmp_path / "tls" / f"{role}.pem").read_bytes())
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        written = [str(n.value) for n in sans]
        assert written == hosts, (role, written)
