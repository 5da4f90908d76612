"""/docs and /redoc work without internet access: every asset they load is served locally."""

import re

import pytest
from fastapi.testclient import TestClient

# Where a page names something to load: attributes, and the Swagger UI config's URLs.
_REFERENCES = re.compile(
    r"""(?:src|href|spec-url)="([^"]+)"|url: '([^']+)'|window\.location\.origin \+ '([^']+)'"""
)


def _references(html: str) -> list[str]:
    return [next(g for g in m.groups() if g) for m in _REFERENCES.finditer(html)]


@pytest.mark.parametrize(
    ("page", "expected"),
    [
        ("/docs", {"swagger-ui-bundle.js", "swagger-ui.css", "openapi.json", "oauth2-redirect"}),
        ("/redoc", {"redoc.standalone.js", "openapi.json"}),
    ],
)
def test_docs_pages_load_nothing_from_outside(
    client: TestClient, page: str, expected: set[str]
) -> None:
    r = client.get(page)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert re.search(r"https?:|//[a-z]", r.text, re.I) is None, r.text
    refs = _references(r.text)
    assert expected <= {ref.rsplit("/", 1)[-1] for ref in refs}
    for ref in refs:
        assert ref.startswith("/"), ref
        asset = client.get(ref)
        assert asset.status_code == 200, ref
        assert asset.content, ref
        if ref.endswith(".css"):  # a stylesheet's own url()s are inline data
            for url in re.findall(r"url\(\s*['\"]?([^'\")]*)", asset.text):
                assert url.startswith("data:"), url


def test_docs_pages_are_not_in_the_spec(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    assert not any(p.startswith(("/docs", "/redoc")) for p in paths)
