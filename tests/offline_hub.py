"""An offline Hugging Face hub for tests: pushes recorded as huggingface_hub makes them, served back by olah.

The hub is not reachable from this project's machines, and olah (a self-hosted hub mirror, PyPI) serves local git
repos but accepts no uploads. So a push is tested in two halves that meet in one folder:

- ``PushRecorder`` stands in for the hub's write API at the lowest level huggingface_hub has (``create_commit``,
  plus repo/branch/tag calls and the server-side card check): LeRobot's and huggingface_hub's own code chooses the
  files (allow / ignore patterns, sub-folders, the dataset card, the ``v3.0`` tag) exactly as it would online, and
  the recorder writes what would have been uploaded into a staging folder per repo;
- ``OfflineHub`` publishes each staging folder as a git repo (branch ``main``, the recorded tags) and serves them with
  olah on localhost, so that clients pull through ``HF_ENDPOINT`` with the real download code.

What stays untested: the hub's own handling of the upload (auth, LFS, server-side refusals).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

OLAH = "olah==0.5.4"
# olah needs a huggingface_hub inside the range lerobot 0.6.1 uses; it runs in its own venv so that its server
# dependencies (fastapi, uvicorn, ...) never touch the project's.
OLAH_HUB_PIN = "huggingface_hub>=1.6,<2"


def olah_cli() -> Path:
    """``olah-cli`` from ``$BGR_OLAH_CLI``, else from a venv under the user cache, made on first use (PyPI)."""
    if os.environ.get("BGR_OLAH_CLI"):
        return Path(os.environ["BGR_OLAH_CLI"])
    venv = Path.home() / ".cache" / "lerobot-bgr" / OLAH.replace("==", "-")
    cli = venv / "bin" / "olah-cli"
    if not cli.exists():
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], check=True)
        subprocess.run([str(venv / "bin" / "pip"), "install", "-q", OLAH, OLAH_HUB_PIN], check=True)
    return cli


class PushRecorder:
    """Patches ``huggingface_hub.HfApi``'s write calls (via pytest's ``monkeypatch``) to record pushes on disk."""

    def __init__(self, staging: Path, monkeypatch, endpoint: str = "https://huggingface.co"):
        import huggingface_hub
        from huggingface_hub import CommitInfo, RepoCard, RepoUrl

        self.staging = staging
        self.tags: dict[tuple[str, str], set[str]] = {}
        self.commits: list[tuple[str, str, list[str]]] = []  # (repo_type, repo_id, paths)

        def create_repo(api, repo_id, *, repo_type=None, **_):
            self.folder(repo_type, repo_id).mkdir(parents=True, exist_ok=True)
            return RepoUrl(f"{endpoint}/{_prefix(repo_type)}{repo_id}", endpoint=endpoint)

        def create_commit(api, repo_id, operations, *, repo_type=None, revision=None, **_):
            if revision not in (None, "main"):
                raise NotImplementedError(f"the push recorder keeps one branch (main), not {revision!r}")
            folder, paths = self.folder(repo_type, repo_id), []
            for op in operations:
                if not isinstance(op, huggingface_hub.CommitOperationAdd):
                    raise NotImplementedError(f"the push recorder only adds files, not {type(op).__name__}")
                target = folder / op.path_in_repo
                target.parent.mkdir(parents=True, exist_ok=True)
                with op.as_file() as src, open(target, "wb") as dst:
                    shutil.copyfileobj(src, dst)
                paths.append(op.path_in_repo)
            self.commits.append((repo_type or "model", repo_id, paths))
            url = f"{endpoint}/{_prefix(repo_type)}{repo_id}/commit/{len(self.commits):040x}"
            return CommitInfo(commit_url=url, commit_message="", commit_description="", oid=f"{len(self.commits):040x}")

        def create_tag(api, repo_id, *, tag, repo_type=None, **_):
            self.tags.setdefault((repo_type or "model", repo_id), set()).add(tag)

        def delete_tag(api, repo_id, *, tag, repo_type=None, **_):
            self.tags.get((repo_type or "model", repo_id), set()).discard(tag)

        def create_branch(api, repo_id, *, branch, **_):
            raise NotImplementedError(f"the push recorder keeps one branch (main), not {branch!r}")

        monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", create_repo)
        monkeypatch.setattr(huggingface_hub.HfApi, "create_commit", create_commit)
        monkeypatch.setattr(huggingface_hub.HfApi, "create_tag", create_tag)
        monkeypatch.setattr(huggingface_hub.HfApi, "delete_tag", delete_tag)
        monkeypatch.setattr(huggingface_hub.HfApi, "create_branch", create_branch)
        # upload_folder chooses its files the same way either path; without hf_xet (HF_HUB_DISABLE_XET, a public
        # switch) it commits them in one create_commit instead of xet's streamed pipeline of server calls
        monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_DISABLE_XET", True)
        # the hub's YAML check of a card is a server call; the card's content is still what gets uploaded
        monkeypatch.setattr(RepoCard, "validate", lambda card, repo_type=None: None)

    def folder(self, repo_type: str | None, repo_id: str) -> Path:
        return self.staging / f"{repo_type or 'model'}s" / repo_id

    def files(self, repo_type: str, repo_id: str) -> list[str]:
        root = self.folder(repo_type, repo_id)
        return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def _prefix(repo_type: str | None) -> str:
    return "" if repo_type in (None, "model") else f"{repo_type}s/"


class OfflineHub:
    """olah on localhost serving git repos published from folders; ``endpoint`` goes into ``HF_ENDPOINT``."""

    def __init__(self, root: Path, port: int):
        self.root, self.port = root, port
        self.mirrors = root / "mirrors"
        self.proc: subprocess.Popen | None = None

    @property
    def endpoint(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def publish(self, repo_type: str, repo_id: str, folder: Path, tags=()) -> Path:
        """``folder`` as the git repo ``<mirrors>/<type>s/<owner>/<name>`` on branch main, with ``tags``."""
        repo = self.mirrors / f"{repo_type}s" / repo_id
        shutil.copytree(folder, repo)
        git = ["git", "-C", str(repo), "-c", "user.name=bgr-tests", "-c", "user.email=tests@localhost"]
        subprocess.run([*git, "init", "-q", "-b", "main"], check=True)
        subprocess.run([*git, "add", "-A"], check=True)
        subprocess.run([*git, "commit", "-q", "-m", "publish"], check=True)
        for tag in tags:
            subprocess.run([*git, "tag", tag], check=True)
        return repo

    def start(self, timeout_s: float = 60.0) -> None:
        toml = self.root / "olah.toml"
        netloc = f"127.0.0.1:{self.port}"
        toml.write_text(
            "[basic]\n"
            f'host = "127.0.0.1"\nport = {self.port}\n'
            f'repos-path = "{self.root / "repos"}"\n'
            f'mirrors-path = ["{self.mirrors}"]\n'
            f'mirror-netloc = "{netloc}"\nmirror-lfs-netloc = "{netloc}"\n'
            "[accessibility]\noffline = true\n"
        )
        log = open(self.root / "olah.log", "wb")  # outside the work tree: the caller's tmp folder
        self.proc = subprocess.Popen([str(olah_cli()), "-c", str(toml)], cwd=self.root, stdout=log, stderr=log)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"olah exited with {self.proc.returncode}: {(self.root / 'olah.log').read_text()}")
            try:
                urllib.request.urlopen(self.endpoint + "/", timeout=2)
                return
            except urllib.error.HTTPError:  # it answered
                return
            except OSError:
                time.sleep(0.5)
        raise TimeoutError(f"olah did not answer on {self.endpoint} within {timeout_s} s")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=20)
