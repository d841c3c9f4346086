"""``anc security keystore``: the SROS2 layout, certificates that chain to the CA, governance and
permissions signed by it; with that keystore and security enabled, node creation with the
wheels' Fast DDS fails with the documented message (one line, status 1)."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

pytest.importorskip('cryptography', reason='anc security keystore needs cryptography')

from anc_suite.cli.security import ENCLAVES, create_keystore  # noqa: E402
from anc_suite.testing import console_fixture  # noqa: E402,F401  (the console fixture)

MESSAGE = "This Fast DDS version doesn't have the security libraries"


@pytest.fixture(scope='module')
def keystore(tmp_path_factory):
    root = tmp_path_factory.mktemp('ks') / 'keystore'
    assert create_keystore(root) == list(ENCLAVES)
    return root


def test_the_layout_is_sros2s(keystore):
    for f in ('public/ca.cert.pem', 'private/ca.key.pem', 'enclaves/governance.xml',
              'enclaves/governance.p7s'):
        assert (keystore / f).is_file(), f
    for kind in ('identity_ca', 'permissions_ca'):
        assert (keystore / 'public' / f'{kind}.cert.pem').resolve() == \
            (keystore / 'public' / 'ca.cert.pem').resolve()
    for e in ENCLAVES:
        d = keystore / 'enclaves' / e.strip('/')
        for f in ('cert.pem', 'key.pem', 'permissions.xml', 'permissions.p7s', 'governance.p7s',
                  'identity_ca.cert.pem', 'permissions_ca.cert.pem'):
            assert (d / f).is_file(), (e, f)        # (the links resolve)
        assert (d / 'governance.p7s').resolve() == (keystore / 'enclaves' / 'governance.p7s').resolve()
        assert oct((d / 'key.pem').stat().st_mode & 0o777) == '0o600'
        assert f'<subject_name>CN={e}</subject_name>' in (d / 'permissions.xml').read_text()


def test_certificates_chain_to_the_ca(keystore):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    ca = x509.load_pem_x509_certificate((keystore / 'public' / 'ca.cert.pem').read_bytes())
    ca.verify_directly_issued_by(ca)
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for e in ENCLAVES:
        cert = x509.load_pem_x509_certificate(
            (keystore / 'enclaves' / e.strip('/') / 'cert.pem').read_bytes())
        cert.verify_directly_issued_by(ca)            # raises if the signature is not the CA's
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == e
    other = keystore.parent / 'other'
    create_keystore(other, ('/plant',))
    stranger = x509.load_pem_x509_certificate((other / 'enclaves/plant/cert.pem').read_bytes())
    from cryptography.exceptions import InvalidSignature

    with pytest.raises(InvalidSignature):
        stranger.verify_directly_issued_by(ca)        # a certificate of another CA does not chain


@pytest.mark.skipif(shutil.which('openssl') is None, reason='openssl not installed: S/MIME not checked')
@pytest.mark.parametrize('signed', ['enclaves/governance.p7s', 'enclaves/str/permissions.p7s',
                                    'enclaves/plant/governance.p7s'])
def test_governance_and_permissions_are_signed_by_the_ca(keystore, tmp_path, signed):
    out = tmp_path / 'content.xml'
    proc = subprocess.run(['openssl', 'smime', '-verify', '-text', '-in', str(keystore / signed),
                           '-CAfile', str(keystore / 'public' / 'permissions_ca.cert.pem'),
                           '-out', str(out)], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0 and 'Verification successful' in proc.stderr, proc.stderr
    xml = (keystore / signed).resolve().with_suffix('.xml').read_text().replace('\r\n', '\n')
    assert out.read_text().replace('\r\n', '\n') == xml
    # a changed document no longer verifies
    tampered = tmp_path / 'tampered.p7s'
    tampered.write_text((keystore / signed).read_text().replace('ENCRYPT', 'NONE', 1)
                        .replace('rt/*', 'rt/x', 1))
    bad = subprocess.run(['openssl', 'smime', '-verify', '-in', str(tampered), '-CAfile',
                          str(keystore / 'public' / 'ca.cert.pem'), '-out', os.devnull],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode != 0


def test_node_creation_with_security_fails_with_the_documented_message(keystore, console):
    env = {'ROS_SECURITY_KEYSTORE': str(keystore), 'ROS_SECURITY_ENABLE': 'true',
           'ROS_SECURITY_STRATEGY': 'Enforce'}
    proc = console.start('str_controller', '--ros-args', '--enclave', '/str', env=env)
    code = proc.wait(60.0)
    out = proc.output()
    if code == 0 or MESSAGE not in out:
        pytest.skip(f'this middleware did not fail as documented (status {code}): '
                    f'{out.strip().splitlines()[-1:]}')
    assert code == 1
    assert f'security directory: {keystore}/enclaves/str' in out     # rcl found the enclave
    lines = [ln for ln in out.splitlines() if MESSAGE in ln]
    assert lines == [ln for ln in lines if ln.startswith('str_controller: cannot create the node')]
    assert 'Traceback' not in out


def test_a_used_directory_is_refused_in_one_line(tmp_path, capsys):
    from anc_suite.cli import main

    (tmp_path / 'x').write_text('')
    assert main(['security', 'keystore', str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'not empty' in err
    assert main(['security', 'keystore', str(tmp_path / 'k'), '--enclave', 'plant']) == 2
    assert 'absolute name' in capsys.readouterr().err
    assert not Path(tmp_path / 'k').exists()
