"""``anc security keystore DIR``: an SROS2-layout keystore for the suite's nodes, made with the
``cryptography`` package (what ``ros2 security create_keystore`` / ``create_enclave`` write).

Layout (one enclave per executable's node, named as the node: ``/plant``, ``/str``, …, plus
``/realtime_host`` for the composed process and ``/anc`` for the command-line tools)::

    DIR/
      public/ca.cert.pem            identity_ca.cert.pem -> ca.cert.pem, permissions_ca… -> ca…
      private/ca.key.pem            identity_ca.key.pem -> ca.key.pem, permissions_ca… -> ca…
      enclaves/governance.xml       governance.p7s (signed by the permissions CA)
      enclaves/<enclave>/cert.pem   key.pem  (the enclave's identity, CN=<enclave>, signed by the CA)
                         permissions.xml  permissions.p7s (signed)  governance.p7s ->
                         identity_ca.cert.pem -> …  permissions_ca.cert.pem -> …

The CA and the enclaves' keys are ECDSA P-256, the certificates and signatures SHA-256, the
signed documents S/MIME (``openssl smime -verify`` checks them against the CA). The
permissions allow each enclave every topic and service (``rt/*``, ``rq/*``, ``rr/*``) of the
domains 0–232, as SROS2 writes them without a policy file: narrow them for a deployment.

A node is run in its enclave with ``ROS_SECURITY_KEYSTORE=DIR ROS_SECURITY_ENABLE=true
ROS_SECURITY_STRATEGY=Enforce`` and ``--ros-args --enclave /plant``. The Fast DDS of the PyPI
wheels has no DDS security plugins: there node creation fails (docs/security.md).
"""
from __future__ import annotations

import datetime
import os
from pathlib import Path

from anc_suite.registry import COMPOSED, NODES

__all__ = ['register', 'ENCLAVES', 'create_keystore', 'main_security']

#: the enclaves the suite's processes run in (their node names), and the tools'
ENCLAVES = (*(f'/{section}' for section in NODES), *(f'/{exe}' for exe in COMPOSED), '/anc')

VALID_DAYS = 3650

GOVERNANCE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains>
        <id_range><min>0</min><max>232</max></id_range>
      </domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"""

PERMISSIONS = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="{enclave}">
      <subject_name>CN={enclave}</subject_name>
      <validity>
        <not_before>{not_before}</not_before>
        <not_after>{not_after}</not_after>
      </validity>
      <allow_rule>
        <domains>
          <id_range><min>0</min><max>232</max></id_range>
        </domains>
        <publish><topics><topic>rt/*</topic><topic>rq/*</topic><topic>rr/*</topic></topics></publish>
        <subscribe><topics><topic>rt/*</topic><topic>rq/*</topic><topic>rr/*</topic></topics></subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
"""


def register(subparsers) -> None:
    """Add ``security`` to the ``anc`` dispatcher."""
    p = subparsers.add_parser('security', help='SROS2 keystore for the suite (see docs/security.md)',
                              description='DDS security (SROS2) for the suite: see docs/security.md.')
    sub = p.add_subparsers(dest='verb', metavar='VERB')
    sub.required = True
    k = sub.add_parser('keystore', help='write an SROS2-layout keystore with an enclave per node')
    k.add_argument('dir', help='the keystore directory (created; must be empty if it exists)')
    k.add_argument('--enclave', action='append', default=None,
                   help='an enclave to create (repeatable; default: every node of the suite)')
    k.set_defaults(func=main_security)


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _cert(subject: str, issuer: str, public_key, signing_key, ca: bool, now):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    b = (x509.CertificateBuilder().subject_name(_name(subject)).issuer_name(_name(issuer))
         .public_key(public_key).serial_number(x509.random_serial_number())
         .not_valid_before(now).not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=None if not ca else 1),
                        critical=True))
    return b.sign(signing_key, hashes.SHA256())


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _sign(data: bytes, cert, key) -> bytes:
    """S/MIME signature of ``data`` (as SROS2 signs governance and permissions)."""
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.serialization import Encoding, pkcs7

    return (pkcs7.PKCS7SignatureBuilder().set_data(data).add_signer(cert, key, hashes.SHA256())
            .sign(Encoding.SMIME, [pkcs7.PKCS7Options.Text, pkcs7.PKCS7Options.DetachedSignature]))


def _write(path: Path, data: bytes, private: bool = False) -> None:
    path.write_bytes(data)
    if private:
        os.chmod(path, 0o600)


def _link(path: Path, target: str) -> None:
    path.symlink_to(target)


def create_keystore(root: str | Path, enclaves=ENCLAVES) -> list[str]:
    """Write the keystore at ``root`` (see the module docstring); returns the enclaves made.
    ValueError: a non-empty ``root``, or an enclave name that is not an absolute ROS name."""
    import re

    from cryptography.hazmat.primitives.asymmetric import ec

    root = Path(root)
    if root.exists() and any(root.iterdir()):
        raise ValueError(f'{root} exists and is not empty: choose a new directory')
    for e in enclaves:
        if not re.fullmatch(r'(/[A-Za-z_][A-Za-z0-9_]*)+', e):
            raise ValueError(f'enclave {e!r} must be an absolute name such as /plant')
    now = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0)
    for d in ('public', 'private', 'enclaves'):
        (root / d).mkdir(parents=True, exist_ok=True)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = _cert('sros2testCA', 'sros2testCA', ca_key.public_key(), ca_key, True, now)
    _write(root / 'public' / 'ca.cert.pem', _pem_cert(ca))
    _write(root / 'private' / 'ca.key.pem', _pem_key(ca_key), private=True)
    for kind in ('identity_ca', 'permissions_ca'):
        _link(root / 'public' / f'{kind}.cert.pem', 'ca.cert.pem')
        _link(root / 'private' / f'{kind}.key.pem', 'ca.key.pem')
    gov = GOVERNANCE.encode()
    _write(root / 'enclaves' / 'governance.xml', gov)
    _write(root / 'enclaves' / 'governance.p7s', _sign(gov, ca, ca_key))
    fmt = '%Y-%m-%dT%H:%M:%S'
    for e in enclaves:
        d = root / 'enclaves' / e.strip('/')
        d.mkdir(parents=True)
        up = '/'.join(['..'] * (e.strip('/').count('/') + 2))      # back to the keystore's root
        key = ec.generate_private_key(ec.SECP256R1())
        cert = _cert(e, 'sros2testCA', key.public_key(), ca_key, False, now)
        _write(d / 'cert.pem', _pem_cert(cert))
        _write(d / 'key.pem', _pem_key(key), private=True)
        perm = PERMISSIONS.format(enclave=e, not_before=now.strftime(fmt),
                                  not_after=(now + datetime.timedelta(days=VALID_DAYS)).strftime(fmt)
                                  ).encode()
        _write(d / 'permissions.xml', perm)
        _write(d / 'permissions.p7s', _sign(perm, ca, ca_key))
        _link(d / 'governance.p7s', f'{up}/enclaves/governance.p7s')
        _link(d / 'identity_ca.cert.pem', f'{up}/public/identity_ca.cert.pem')
        _link(d / 'permissions_ca.cert.pem', f'{up}/public/permissions_ca.cert.pem')
    return list(enclaves)


def main_security(args) -> int:
    from anc_suite.cli import CliError

    try:
        import cryptography  # noqa: F401
    except ImportError:
        raise CliError('anc security keystore needs the cryptography package '
                       '(pip install cryptography)') from None
    try:
        made = create_keystore(args.dir, tuple(args.enclave) if args.enclave else ENCLAVES)
    except (ValueError, OSError) as exc:
        raise CliError(str(exc)) from None
    print(f'keystore {args.dir}: CA, governance and {len(made)} enclaves ({", ".join(made)})')
    print(f'run a node in its enclave: ROS_SECURITY_KEYSTORE={args.dir} ROS_SECURITY_ENABLE=true '
          'ROS_SECURITY_STRATEGY=Enforce str_controller --ros-args --enclave /str')
    return 0
