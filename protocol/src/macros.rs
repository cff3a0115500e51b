//! Declarative macros shared by the message modules.

/// Defines a one-byte wire code enum whose codes unknown to this build round-trip through an
/// `Unknown(u8)` variant instead of failing to decode, after smoltcp's `enum_with_unknown!`.
///
/// Each known variant is written `Variant = byte => "snake_case_name"`; the macro adds
/// `Unknown(u8)` and generates:
///
/// - `const fn to_u8` / `const fn from_u8` and `From<u8>` / `From<Enum> for u8`;
/// - `const fn as_str`, the stable snake_case name of a known code (`"unknown"` for
///   `Unknown`), the name that logs, JSON and the command line print;
/// - `Display`: the name, or `unknown(0x..)` with the byte for an unknown code;
/// - serde as the single byte (postcard: one byte) and `MaxSize` of 1.
///
/// The derives come from the caller, so `Debug` (and thus anything printed with `{:?}`)
/// stays the derived one.
macro_rules! enum_with_unknown {
    (
        $( #[$enum_attr:meta] )*
        pub enum $name:ident {
            $(
                $( #[$variant_attr:meta] )*
                $variant:ident = $value:literal => $text:literal
            ),+ $(,)?
        }
    ) => {
        $( #[$enum_attr] )*
        pub enum $name {
            $(
                $( #[$variant_attr] )*
                $variant,
            )+
            /// A code this build does not know.
            Unknown(u8),
        }

        impl $name {
            /// The code's byte on the wire.
            pub const fn to_u8(self) -> u8 {
                match self {
                    $( Self::$variant => $value, )+
                    Self::Unknown(c) => c,
                }
            }

            /// The code for a byte from the wire.
            pub const fn from_u8(c: u8) -> Self {
                match c {
                    $( $value => Self::$variant, )+
                    c => Self::Unknown(c),
                }
            }

            /// The stable snake_case name of the code (`"unknown"` for an unknown code).
            pub const fn as_str(self) -> &'static str {
                match self {
                    $( Self::$variant => $text, )+
                    Self::Unknown(_) => "unknown",
                }
            }
        }

        impl ::core::convert::From<u8> for $name {
            fn from(c: u8) -> Self {
                Self::from_u8(c)
            }
        }

        impl ::core::convert::From<$name> for u8 {
            fn from(code: $name) -> Self {
                code.to_u8()
            }
        }

        impl ::core::fmt::Display for $name {
            fn fmt(&self, f: &mut ::core::fmt::Formatter<'_>) -> ::core::fmt::Result {
                match self {
                    Self::Unknown(c) => write!(f, "unknown({c:#04x})"),
                    known => f.write_str(known.as_str()),
                }
            }
        }

        impl ::serde::Serialize for $name {
            fn serialize<S: ::serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_u8(self.to_u8())
            }
        }

        impl<'de> ::serde::Deserialize<'de> for $name {
            fn deserialize<D: ::serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                <u8 as ::serde::Deserialize<'de>>::deserialize(d).map(Self::from_u8)
            }
        }

        impl ::postcard::experimental::max_size::MaxSize for $name {
            const POSTCARD_MAX_SIZE: usize = 1;
        }
    };
}
