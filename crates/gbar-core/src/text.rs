//! Input quoted in messages: cut to a readable length.

use std::borrow::Cow;

/// The most characters of an input a message quotes.
pub const EXCERPT_CHARS: usize = 80;

/// `s` as a message quotes it: whole up to [`EXCERPT_CHARS`] characters, else its first
/// [`EXCERPT_CHARS`] followed by `… (N bytes)`, N the length of the whole input. A 100 MB field
/// of a file then makes a message of one line, not 100 MB on stderr.
pub fn excerpt(s: &str) -> Cow<'_, str> {
    match s.char_indices().nth(EXCERPT_CHARS) {
        None => Cow::Borrowed(s),
        Some((cut, _)) => Cow::Owned(format!("{}… ({} bytes)", &s[..cut], s.len())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_input_is_whole_and_long_input_is_cut_on_a_character_boundary() {
        assert_eq!(excerpt("wall"), "wall");
        let exact = "é".repeat(EXCERPT_CHARS);
        assert_eq!(excerpt(&exact), exact);
        let long = "é".repeat(EXCERPT_CHARS + 1);
        assert_eq!(
            excerpt(&long),
            format!("{}… ({} bytes)", "é".repeat(EXCERPT_CHARS), long.len())
        );
    }
}
