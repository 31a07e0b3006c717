//! Which URLs may receive webhooks: `http` or `https`, a host, no credentials, and — unless
//! the operator passes `--webhook-allow-private` — no address that is private, loopback,
//! link-local, shared (carrier-grade NAT), unspecified, multicast or reserved, so that a
//! key holder cannot make the service post into its own network. The rule is checked
//! when a webhook is made (every address its host resolves to) and again at each
//! delivery by [`GuardedResolver`], so a name that later resolves elsewhere is caught.

use reqwest::Url;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::sync::Arc;

/// Whether `ip` is an address of the public internet (see the module's rule).
pub fn is_public(ip: IpAddr) -> bool {
    match ip {
        IpAddr::V4(v4) => is_public_v4(v4),
        IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
            Some(v4) => is_public_v4(v4),
            None => is_public_v6(v6),
        },
    }
}

fn is_public_v4(ip: Ipv4Addr) -> bool {
    let [a, b, ..] = ip.octets();
    !(ip.is_private()
        || ip.is_loopback()
        || ip.is_link_local()
        || ip.is_unspecified()
        || ip.is_broadcast()
        || ip.is_multicast()
        || ip.is_documentation()
        || a == 0
        // 100.64.0.0/10, shared address space (RFC 6598).
        || (a == 100 && (64..128).contains(&b))
        // 192.0.0.0/24, protocol assignments (RFC 6890).
        || (a == 192 && b == 0 && ip.octets()[2] == 0)
        // 198.18.0.0/15, benchmarking (RFC 2544).
        || (a == 198 && (18..20).contains(&b))
        // 240.0.0.0/4, reserved.
        || a >= 240)
}

fn is_public_v6(ip: Ipv6Addr) -> bool {
    let first = ip.segments()[0];
    !(ip.is_loopback()
        || ip.is_unspecified()
        || ip.is_multicast()
        // fc00::/7, unique local.
        || (first & 0xfe00) == 0xfc00
        // fe80::/10, link-local.
        || (first & 0xffc0) == 0xfe80
        // 2001:db8::/32, documentation.
        || (first == 0x2001 && ip.segments()[1] == 0x0db8)
        // 64:ff9b:1::/48, local-use NAT64 (RFC 8215).
        || (first == 0x0064 && ip.segments()[1] == 0xff9b && ip.segments()[2] == 1))
}

/// `text` as a receiver's URL, or why it cannot be one (before any address is looked
/// up): at most 2 000 characters, `http` or `https`, with a host, without a user or a
/// password (a receiver authenticates deliveries by their signature) and without a
/// fragment.
pub fn parse(text: &str) -> Result<Url, String> {
    if text.len() > 2000 {
        return Err("at most 2000 characters".into());
    }
    let url = Url::parse(text).map_err(|e| format!("not a URL: {e}"))?;
    if !matches!(url.scheme(), "http" | "https") {
        return Err(format!("must be http or https, not `{}`", url.scheme()));
    }
    if url.host_str().is_none_or(str::is_empty) {
        return Err("must name a host".into());
    }
    if !url.username().is_empty() || url.password().is_some() {
        return Err("must not carry a user or password".into());
    }
    if url.fragment().is_some() {
        return Err("must not carry a fragment (`#…`)".into());
    }
    Ok(url)
}

/// The longest wait for a name's addresses when a webhook is made.
const LOOKUP_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

/// The addresses the host of `url` resolves to now, or why the URL may not receive:
/// it resolves to nothing, or (unless `allow_private`) one of its addresses is not
/// public.
pub async fn check(url: &Url, allow_private: bool) -> Result<Vec<SocketAddr>, String> {
    let host = url.host_str().unwrap_or_default();
    let port = url.port_or_known_default().unwrap_or(80);
    let literal = host.trim_start_matches('[').trim_end_matches(']');
    let addresses: Vec<SocketAddr> = match literal.parse::<IpAddr>() {
        Ok(ip) => vec![SocketAddr::new(ip, port)],
        Err(_) => tokio::time::timeout(LOOKUP_TIMEOUT, tokio::net::lookup_host((host, port)))
            .await
            .map_err(|_| format!("cannot resolve `{host}` within {LOOKUP_TIMEOUT:?}"))?
            .map_err(|e| format!("cannot resolve `{host}`: {e}"))?
            .collect(),
    };
    if addresses.is_empty() {
        return Err(format!("`{host}` resolves to no address"));
    }
    if let Some(refused) = addresses
        .iter()
        .find(|a| !allow_private && !is_public(a.ip()))
    {
        return Err(format!(
            "`{host}` resolves to {}, a private, loopback, link-local or reserved address; \
             the operator may allow such receivers with --webhook-allow-private",
            refused.ip()
        ));
    }
    Ok(addresses)
}

/// The delivery client's resolver: the system's, with the addresses the rule refuses
/// taken out (a name left with none fails the attempt, naming why).
#[derive(Clone, Debug)]
pub struct GuardedResolver {
    /// `--webhook-allow-private`.
    pub allow_private: bool,
}

impl reqwest::dns::Resolve for GuardedResolver {
    fn resolve(&self, name: reqwest::dns::Name) -> reqwest::dns::Resolving {
        let allow_private = self.allow_private;
        Box::pin(async move {
            let host = name.as_str().to_string();
            let found: Vec<SocketAddr> = tokio::net::lookup_host((host.as_str(), 0))
                .await?
                .filter(|a| allow_private || is_public(a.ip()))
                .collect();
            if found.is_empty() {
                return Err(format!("`{host}` resolves to no address a webhook may reach").into());
            }
            let addresses: reqwest::dns::Addrs = Box::new(found.into_iter());
            Ok(addresses)
        })
    }
}

impl GuardedResolver {
    /// The resolver, shared as the client builder wants it.
    pub fn shared(allow_private: bool) -> Arc<GuardedResolver> {
        Arc::new(GuardedResolver { allow_private })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn public_and_refused_addresses() {
        for public in ["93.184.216.34", "8.8.8.8", "2606:4700::1111", "100.128.0.1"] {
            assert!(is_public(public.parse().unwrap()), "{public}");
        }
        for refused in [
            "127.0.0.1",
            "10.1.2.3",
            "172.16.0.1",
            "192.168.1.1",
            "169.254.169.254",
            "100.64.0.1",
            "0.0.0.0",
            "255.255.255.255",
            "224.0.0.1",
            "198.18.0.1",
            "240.0.0.1",
            "::1",
            "::",
            "fe80::1",
            "fd00::1",
            "::ffff:127.0.0.1",
            "::ffff:10.0.0.1",
            "2001:db8::1",
        ] {
            assert!(!is_public(refused.parse().unwrap()), "{refused}");
        }
    }

    #[test]
    fn urls_that_cannot_receive_are_refused_with_the_reason() {
        assert!(parse("https://hooks.example.org/hemotwin?site=a").is_ok());
        for (bad, reason) in [
            ("ftp://example.org/", "http or https"),
            ("file:///etc/passwd", "http or https"),
            ("https://user:pw@example.org/", "user or password"),
            ("https://example.org/#x", "fragment"),
            ("not a url", "not a URL"),
        ] {
            let message = parse(bad).unwrap_err();
            assert!(message.contains(reason), "{bad}: {message}");
        }
    }

    #[tokio::test]
    async fn a_loopback_receiver_needs_the_operator_flag() {
        let url = parse("http://127.0.0.1:9/hook").unwrap();
        let refused = check(&url, false).await.unwrap_err();
        assert!(refused.contains("--webhook-allow-private"), "{refused}");
        assert_eq!(check(&url, true).await.unwrap().len(), 1);
        let named = parse("http://localhost:9/hook").unwrap();
        assert!(check(&named, false).await.is_err());
        let v6 = parse("http://[::1]:9/hook").unwrap();
        assert!(check(&v6, false).await.is_err());
    }
}
